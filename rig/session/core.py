"""A session: one bus, the rig's drivers on it, a clock, and (for ``sim``) the simulated rig.

    with Session("sim", seed=1) as s:          # accelerated, deterministic
        s.motor.enable(); s.motor.set_speed_rpm(30)
        s.sleep(5.0)                           # 5 s of simulated time
        print(s.drivers.dynamometer.latest)

Bus spec ``sim``: a private virtual channel (unique name), a host bus and a sim bus (both
``preserve_timestamps=True``: frames carry simulated time), the simulated rig from
``sim.rig`` and an :class:`~rig.session.clock.AcceleratedClock`. With ``realtime=True`` the simulated
rig instead paces itself to the wall clock in a thread (``SimulatedRig.run_realtime``) and
the session runs as on any real bus. Any other spec: the bus from
:func:`rig.session.bus.open_bus`, a ``can.Notifier`` owned by the session feeding the listeners, the
motor heartbeat with ``send_periodic`` and a :class:`~rig.session.clock.WallClock`.

With ``control=False`` (monitor, check) the session never sends a command frame.
Closing (idempotent, also on errors) leaves the motor at zero: the motor driver sends a last
zero/disabled command, then listeners are stopped (like ``can.Notifier.stop``), the simulated
rig is closed and every bus is shut down, so no virtual channel stays open.
"""

from __future__ import annotations

import logging
import os
import queue
import threading
import uuid
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import can
from can.interfaces.virtual import VirtualBus

from rig.config.rig import RigConfig, load_rig_config
from rig.errors import BusError, RigError
from rig.session.bus import SIM_SPEC, open_bus
from rig.session.clock import AcceleratedClock, Clock, TickHook, WallClock

log = logging.getLogger("rig.session.core")

#: ``factory(bus, db, rig_config_dict, plant_config, seed, faults)`` -> a simulated rig with
#: ``advance(dt_s)``, ``time_s``, ``set_disk_stack(n)``, ``close()`` (``sim.rig.SimulatedRig``).
RigFactory = Callable[..., Any]

_MESSAGE_SLOTS = {"__weakref__", "arbitration_id", "bitrate_switch", "channel", "data", "dlc",
                  "error_state_indicator", "is_error_frame", "is_extended_id", "is_fd",
                  "is_remote_frame", "is_rx", "timestamp"}
#: python-can's Message has exactly these slots: :func:`_copy_message` may set them itself
_FAST_COPY = set(getattr(can.Message, "__slots__", ())) == _MESSAGE_SLOTS
_new = object.__new__


def _copy_message(msg: can.Message) -> can.Message:
    """``copy.deepcopy(msg)``: for a plain ``can.Message`` (a str, int or no channel) the same
    fields as ``Message.__deepcopy__`` gives, set directly instead of through the constructor
    (what the motor driver's MOTOR_CMD costs the virtual bus); anything else its own deep copy."""
    channel = msg.channel
    if not _FAST_COPY or type(msg) is not can.Message or not (
            channel is None or type(channel) in (str, int)):
        return msg.__deepcopy__({})  # what copy.deepcopy(msg) calls
    m = _new(can.Message)
    m.timestamp = msg.timestamp
    m.arbitration_id = msg.arbitration_id
    m.is_extended_id = msg.is_extended_id
    m.is_remote_frame = msg.is_remote_frame
    m.is_error_frame = msg.is_error_frame
    m.channel = channel
    m.is_fd = msg.is_fd
    m.is_rx = msg.is_rx
    m.bitrate_switch = msg.bitrate_switch
    m.error_state_indicator = msg.error_state_indicator
    m.data = bytearray() if msg.is_remote_frame else bytearray(msg.data)
    m.dlc = msg.dlc
    return m


class AcceleratedVirtualBus(VirtualBus):
    """Either end (sim, host) of the private virtual channel of an accelerated session.

    Delivers like :meth:`VirtualBus.send` (each receiver gets ``deepcopy(msg)`` with the
    channel id and ``is_rx`` set; the timestamp is kept: ``preserve_timestamps`` is forced
    on), but appends to the receivers' (unbounded) queues without taking their locks or
    notifying waiters: in accelerated mode one thread sends (the motor driver's ``poll``,
    ``SimulatedRig.advance``) and then reads (the simulator with ``recv(0)``, the clock by
    taking the host queue whole, :meth:`rig.session.clock.AcceleratedClock.drain`); nobody blocks
    in ``recv``. ``recv(0)`` on an empty queue returns None at once (no lock, no
    ``queue.Empty`` raised and caught): the simulator asks once per clock chunk.
    """

    def __init__(self, channel: str, **kwargs: Any) -> None:
        kwargs["preserve_timestamps"] = True
        super().__init__(channel=channel, **kwargs)

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        if not self._open:
            self._check_if_open()  # raises CanOperationError
        own = self.queue
        for bus_queue in self.channel:
            if bus_queue is own and not self.receive_own_messages:
                continue
            msg_copy = _copy_message(msg)
            msg_copy.channel = self.channel_id
            msg_copy.is_rx = bus_queue is not own
            if bus_queue.maxsize > 0:  # a bounded queue: python-can's blocking put
                try:
                    bus_queue.put(msg_copy, block=True, timeout=timeout)
                except queue.Full:
                    raise can.CanOperationError(
                        "Could not send message to one or more recipients") from None
            else:
                bus_queue.queue.append(msg_copy)

    def recv(self, timeout: float | None = None) -> can.Message | None:
        if timeout == 0 and self._open and not self.queue.queue:
            return None  # what VirtualBus.recv(0) returns on an empty queue
        return super().recv(timeout)


def _default_rig_factory(bus: can.BusABC, db: Any, rig_config: dict[str, Any],
                         plant_config: dict[str, Any] | None, seed: int,
                         faults: Sequence[Any]) -> Any:
    try:
        from sim.rig import SimulatedRig
    except ImportError as err:
        raise RigError(f"bus spec 'sim': the simulated rig (sim.rig) is not available: {err}") \
            from err
    if plant_config is None:
        from rig.config.sim import load_plant_config

        plant_config = load_plant_config()
    return SimulatedRig(bus, db, rig_config, plant_config=plant_config, seed=seed,
                        faults=tuple(faults))


class Session:
    """Bus + drivers + clock (+ simulated rig). See the module docstring."""

    def __init__(
        self,
        bus_spec: str | None = None,
        *,
        config: RigConfig | str | Path | None = None,
        db: Any = None,
        control: bool = True,
        seed: int = 0,
        faults: Sequence[Any] = (),
        plant_config: dict[str, Any] | None = None,
        rig_factory: RigFactory | None = None,
        bus_kwargs: dict[str, Any] | None = None,
        realtime: bool = False,
    ) -> None:
        from drivers import DriverSet

        self.config: RigConfig = config if isinstance(config, RigConfig) \
            else load_rig_config(config)
        self.spec: str = bus_spec or self.config.bus_spec
        self.db = db if db is not None else self.config.load_dbc()
        self.control = control
        self.sim: Any = None
        #: the simulated plant's validated sim.yaml mapping (None on a real bus)
        self.plant_config: dict[str, Any] | None = None
        self.sim_error: BaseException | None = None
        self.notifier: can.Notifier | None = None
        self.channel: str | None = None
        self._buses: list[can.BusABC] = []
        self._listeners: list[can.Listener] = []
        self._closed = False
        self._sim_thread: threading.Thread | None = None
        self._sim_stop = threading.Event()
        try:
            if self.spec == SIM_SPEC:
                self.mode = "realtime" if realtime else "accelerated"
                self.bus = self._open_sim(rig_factory or _default_rig_factory, seed, faults,
                                          plant_config)
            else:
                self.mode = "realtime"
                self.bus = open_bus(self.spec, bitrate_bps=self.config.bitrate_bps,
                                    options=self.config.bus_options,
                                    **(bus_kwargs or {}))
                self._buses.append(self.bus)
            self.drivers = DriverSet.from_config(self.bus, self.db, self.config.raw)
            self._listeners.append(self.drivers)
            self.clock: Clock
            if self.mode == "accelerated":
                pollers = [self.drivers.motor.poll] if control and "motor" in self.drivers else []
                self.clock = AcceleratedClock(self.sim, self.bus, self._listeners, pollers)
                if "motor" in self.drivers:
                    self.drivers.motor.time_source = self.clock.now
            else:
                self.notifier = can.Notifier(self.bus, list(self._listeners), timeout=0.05)
                self.clock = WallClock(self._check_notifier)
                if control and "motor" in self.drivers:
                    self.drivers.motor.start_heartbeat()
                if self.sim is not None:
                    self._sim_thread = threading.Thread(
                        target=self._run_sim_realtime, name="simulated-rig", daemon=True)
                    self._sim_thread.start()
        except BaseException:
            self.close()
            raise

    def _open_sim(self, factory: RigFactory, seed: int, faults: Sequence[Any],
                  plant_config: dict[str, Any] | None) -> can.BusABC:
        self.channel = f"rig-sim-{os.getpid()}-{uuid.uuid4().hex[:12]}"
        sim_bus: can.BusABC
        host_bus: can.BusABC
        if self.mode == "accelerated":
            # MOTOR_CMD frames carry the sim time they were sent at (preserve_timestamps)
            sim_bus = AcceleratedVirtualBus(self.channel)
            self._buses.append(sim_bus)
            host_bus = AcceleratedVirtualBus(self.channel)
        else:
            sim_bus = can.Bus(interface="virtual", channel=self.channel, ignore_config=True,
                              preserve_timestamps=True)
            self._buses.append(sim_bus)
            host_bus = can.Bus(interface="virtual", channel=self.channel, ignore_config=True,
                               preserve_timestamps=False)
        self._buses.append(host_bus)
        if plant_config is None and factory is _default_rig_factory:
            from rig.config.sim import load_plant_config

            plant_config = load_plant_config()
        self.plant_config = plant_config
        self.sim = factory(sim_bus, self.db, self.config.raw, plant_config, seed, faults)
        return host_bus

    def _run_sim_realtime(self) -> None:
        try:
            self.sim.run_realtime(stop_event=self._sim_stop)
        except Exception as err:  # the drivers see the rig go silent (stale)
            self.sim_error = err
            log.error("simulated rig stopped: %r", err)

    # ----- use ------------------------------------------------------------------------
    @property
    def motor(self) -> Any:
        """The motor driver (``drivers.MotorDriver``)."""
        return self.drivers.motor

    def now(self) -> float:
        """Current time of the session's clock (sim time, or wall-clock epoch seconds)."""
        return self.clock.now()

    def sleep(self, dt_s: float) -> None:
        """Let ``dt_s`` seconds pass on the session's clock (frames flow meanwhile)."""
        if self._closed:
            raise RigError("session is closed")
        self.clock.sleep(dt_s)

    def on_tick(self, callback: TickHook) -> Callable[[], None]:
        """Run ``callback(now_s)`` after every clock chunk (<= 10 ms); returns a remover."""
        return self.clock.on_tick(callback)

    def set_disk_stack(self, n_disks: int) -> None:
        """Simulated rig only: the operator's disk-stack change (an action on the plant)."""
        if self.sim is None:
            raise RigError("set_disk_stack: only the simulated rig can change its own disks; "
                           "on the real rig the operator does it")
        self.sim.set_disk_stack(n_disks)

    def add_listener(self, listener: can.Listener, *, include_sent: bool = True) -> None:
        """Feed ``listener`` every received frame (and, with ``include_sent``, every frame
        the host sends). It is stopped when the session closes, like with ``can.Notifier``."""
        self._listeners.append(listener)
        if self.notifier is not None:
            self.notifier.add_listener(listener)
        if include_sent and "motor" in self.drivers:
            self.drivers.motor.on_sent(listener.on_message_received)

    def remove_listener(self, listener: can.Listener) -> None:
        """Stop feeding ``listener`` received frames (it is not stopped)."""
        if listener in self._listeners:
            self._listeners.remove(listener)
        if self.notifier is not None and listener in self.notifier.listeners:
            self.notifier.remove_listener(listener)
        if "motor" in self.drivers:
            self.drivers.motor.remove_on_sent(listener.on_message_received)

    def _check_notifier(self) -> None:
        if self.notifier is not None and self.notifier.exception is not None:
            raise BusError(f"bus {self.spec!r}: receiving stopped: {self.notifier.exception!r}")

    # ----- close ----------------------------------------------------------------------
    def close(self) -> None:
        """Motor to zero, listeners stopped, simulated rig closed, buses shut down."""
        if self._closed:
            return
        self._closed = True
        drivers = getattr(self, "drivers", None)
        steps: list[tuple[str, Callable[[], None]]] = []
        if drivers is not None:
            steps.append(("drivers", drivers.close))  # the motor's last zero frame
        if self.notifier is not None:
            steps.append(("notifier", self.notifier.stop))  # stops its listeners too
        else:
            for listener in self._listeners:
                stop = getattr(listener, "stop", None)
                if stop is not None and listener is not drivers:
                    steps.append((f"listener {listener!r}", stop))
        if self._sim_thread is not None:
            thread = self._sim_thread

            def stop_thread() -> None:
                self._sim_stop.set()
                thread.join(timeout=5.0)

            steps.append(("simulated rig thread", stop_thread))
        if self.sim is not None:
            steps.append(("simulated rig", self.sim.close))
        for bus in self._buses:
            steps.append((f"bus {bus.channel_info}", bus.shutdown))
        for what, step in steps:
            try:
                step()
            except Exception as err:  # keep closing the rest
                log.warning("session close: %s failed: %r", what, err)

    @property
    def closed(self) -> bool:
        return self._closed

    def __enter__(self) -> Session:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
