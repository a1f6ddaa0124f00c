"""The base device driver: a python-can listener that decodes, times and health-tracks frames.

Template (as python-can's ``BusABC.recv`` / ``_recv_internal``): the public
:meth:`DeviceDriver.on_message_received` is written once here; subclasses register their
frames in :meth:`DeviceDriver._setup` with :meth:`DeviceDriver._route` and implement one
private ``_decode_*`` hook per frame, which gets its route, the decoded values tuple and the
message.

Every frame a driver receives lands in exactly one *category* of :class:`DriverHealth`
(``frames``, ``heartbeats``, ``commands_seen``, ``wrong_length``, ``decode_errors``,
``unknown``, ``error_frames``, ``remote_frames``), so ``health.received`` is the sum and a
fuzz test can account for every frame. ``lost``, ``duplicates``, ``out_of_range``,
``saturated``, ``status_not_ok`` are *properties* of decoded data frames, counted beside.
Nothing escapes a listener: problems are counted and logged once per kind.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass
from typing import Any, ClassVar, Generic, TypeVar

import can

from drivers.codec import Codec, CodecError, MessageCodec

log = logging.getLogger("drivers")

#: Device status values of every data frame's ``*_Status`` signal.
STATUS_OK, STATUS_WARNING, STATUS_SENSOR_FAULT, STATUS_SATURATED, STATUS_CALIBRATING = range(5)
STATUS_MAX_DEFINED = STATUS_CALIBRATING

SampleT = TypeVar("SampleT")


@dataclass(slots=True)
class DriverHealth:
    """Counters of one driver. Categories (one per received frame) first, then properties."""

    frames: int = 0  # data frames decoded
    heartbeats: int = 0  # node heartbeat frames
    commands_seen: int = 0  # frames with the id of a command this driver sends (another host)
    wrong_length: int = 0
    decode_errors: int = 0
    unknown: int = 0  # ids (or extended ids) not belonging to this driver
    error_frames: int = 0
    remote_frames: int = 0
    # properties of decoded data frames
    lost: int = 0  # frames missing, from counter gaps
    duplicates: int = 0  # repeated or out-of-order counters (not published)
    out_of_range: int = 0
    saturated: int = 0
    status_not_ok: int = 0
    # other
    stale: bool = True  # as of the last is_stale() call (True before any frame)
    stale_events: int = 0  # transitions fresh -> stale seen by is_stale()
    listener_errors: int = 0  # exceptions reported through on_error
    subscriber_errors: int = 0  # exceptions raised by subscribe() callbacks
    send_retries: int = 0
    send_errors: int = 0

    CATEGORIES: ClassVar[tuple[str, ...]] = (
        "frames", "heartbeats", "commands_seen", "wrong_length", "decode_errors", "unknown",
        "error_frames", "remote_frames",
    )

    @property
    def received(self) -> int:
        """Every frame this driver was handed (the sum of the categories)."""
        return (self.frames + self.heartbeats + self.commands_seen + self.wrong_length
                + self.decode_errors + self.unknown + self.error_frames + self.remote_frames)

    def as_dict(self) -> dict[str, Any]:
        out = asdict(self)
        out["received"] = self.received
        return out


class SampleClock:
    """Rebuilds device sample times from a rolling 8-bit counter.

    ``t_s = t_first + k * period_s`` where ``k`` is the unwrapped counter and ``t_first`` the
    receive time of the first frame. Gaps of more than one counter wrap are resolved with the
    receive times (a silent node for 1 s at 1 kHz is 1000 lost frames, not 1000 mod 256).
    """

    __slots__ = ("k", "last_counter", "last_rx_s", "modulo", "next_max_elapsed", "period_s",
                 "t_first_s")

    def __init__(self, period_s: float, modulo: int = 256) -> None:
        self.period_s = period_s
        self.modulo = modulo
        #: For the next counter (step 1): the most periods since the last frame before the
        #: receive times are trusted instead (``elapsed > step + modulo // 2``).
        self.next_max_elapsed = 1 + modulo // 2
        self.t_first_s: float | None = None
        self.k = 0
        self.last_counter = 0
        self.last_rx_s = 0.0

    def reset(self) -> None:
        self.t_first_s = None
        self.k = 0

    def update(self, counter: int, rx_s: float) -> tuple[float, int] | None:
        """``(t_s, lost)`` for a frame, or None for a repeated/out-of-order counter."""
        if self.t_first_s is None:
            self.t_first_s = rx_s
            self.k = 0
            self.last_counter = counter
            self.last_rx_s = rx_s
            return rx_s, 0
        modulo = self.modulo
        step = (counter - self.last_counter) % modulo
        elapsed = (rx_s - self.last_rx_s) / self.period_s
        half = modulo // 2
        if elapsed > step + half:  # more than a wrap went by: trust the receive times
            step += modulo * round((elapsed - step) / modulo)
        elif step == 0 or (step > half and elapsed < step - half):
            return None  # repeated counter, or an older frame arriving late (out of order)
        self.k += step
        self.last_counter = counter
        self.last_rx_s = rx_s
        return self.t_first_s + self.k * self.period_s, step - 1

    def update_many(self, counters: Any, rx_s: Any) -> tuple[Any, Any]:
        """:meth:`update` for a whole array of frames: ``(t_s, kept)`` where ``kept`` marks the
        frames :meth:`update` would time (the others are repeated or out-of-order counters) and
        ``t_s`` holds their sample times. Vectorised (numpy) when no frame is rejected, else
        frame by frame through :meth:`update`; both give the same numbers (tested)."""
        import numpy as np

        c = np.asarray(counters, dtype=np.int64)
        rx = np.asarray(rx_s, dtype=np.float64)
        n = c.size
        if n == 0:
            return np.zeros(0), np.zeros(0, dtype=bool)
        modulo = self.modulo
        half = modulo // 2
        if self.t_first_s is None:
            prev_c = np.concatenate(([c[0]], c[:-1]))
            prev_rx = np.concatenate(([rx[0]], rx[:-1]))
        else:
            prev_c = np.concatenate(([self.last_counter], c[:-1]))
            prev_rx = np.concatenate(([self.last_rx_s], rx[:-1]))
        step = (c - prev_c) % modulo
        elapsed = (rx - prev_rx) / self.period_s
        wrap = elapsed > step + half
        step = np.where(wrap, step + modulo * np.round((elapsed - step) / modulo).astype(np.int64),
                        step)
        rejected = ~wrap & ((step == 0) | ((step > half) & (elapsed < step - half)))
        first = self.t_first_s is None
        if first:
            rejected[0] = False
            step[0] = 0
        if rejected.any():  # the reference frame changes after a rejection: go one by one
            times: Any = np.empty(n)
            kept = np.zeros(n, dtype=bool)
            for i, (ci, ri) in enumerate(zip(c.tolist(), rx.tolist())):
                timed = self.update(ci, ri)
                if timed is not None:
                    times[i] = timed[0]
                    kept[i] = True
            return times[kept], kept
        if first:
            self.t_first_s = float(rx[0])
            self.k = 0
        k = self.k + np.cumsum(step)
        t_first = self.t_first_s
        assert t_first is not None
        self.k = int(k[-1])
        self.last_counter = int(c[-1])
        self.last_rx_s = float(rx[-1])
        times = t_first + k * self.period_s
        if first:
            times[0] = rx[0]  # update() returns the receive time itself for the first frame
        return times, np.ones(n, dtype=bool)


class Route:
    """How a driver handles one frame id: expected length, decoder, hook, sample clock."""

    __slots__ = ("clock", "codec", "decode", "hook", "kind", "length")

    def __init__(
        self,
        codec: MessageCodec,
        decode: Callable[[bytes | bytearray], tuple[Any, ...]],
        hook: Callable[[Route, tuple[Any, ...], can.Message], None],
        clock: SampleClock | None,
        kind: str,
    ) -> None:
        self.codec = codec
        self.length = codec.length
        self.decode = decode
        self.hook = hook
        self.clock = clock
        self.kind = kind  # "data" | "heartbeat" | "command"


def find_signals(codec: MessageCodec, suffixes: Sequence[str]) -> list[str]:
    """Names of the signals of ``codec`` ending with each suffix (exactly one match each)."""
    names = []
    for suffix in suffixes:
        found = [n for n in codec.signals if n.endswith(suffix)]
        if len(found) != 1:
            raise CodecError(
                f"message {codec.name}: expected one signal ending in {suffix!r}, found {found}"
            )
        names.append(found[0])
    return names


def config_number(config: Mapping[str, Any], section: str, key: str) -> float:
    """A finite number from ``config[section][key]``; a missing/bad value raises DriverError."""
    from drivers.errors import DriverError

    try:
        value = config[section][key]
    except (KeyError, TypeError):
        raise DriverError(f"driver config: {section}.{key} missing") from None
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise DriverError(f"driver config: {section}.{key}: expected a finite number, "
                          f"found {value!r}")
    return float(value)


class DeviceDriver(can.Listener, Generic[SampleT]):
    """Base of every device adapter. Handed ``(bus, db, config)``; never creates them.

    ``config`` is one device's section (see :func:`drivers.device_config`): ``frames``,
    ``heartbeat``, ``command``, ``stale_periods``, ``calibration`` (that device's) and
    ``limits`` (the rig's). Missing ``frames``/``heartbeat`` fall back to the class defaults.
    """

    device: ClassVar[str] = ""
    default_frames: ClassVar[tuple[str, ...]] = ()
    default_heartbeat: ClassVar[str | None] = None

    def __init__(self, bus: can.BusABC | None, db: Any, config: Mapping[str, Any] | None = None):
        self.bus = bus
        self.db = db
        self.config: dict[str, Any] = dict(config or {})
        self.name: str = str(self.config.get("name", self.device))
        self.codec = Codec.for_database(db)
        self.health = DriverHealth()
        self.latest: SampleT | None = None
        self.calibration: dict[str, Any] = dict(self.config.get("calibration") or {})
        self.limits: dict[str, Any] = dict(self.config.get("limits") or {})
        self.stale_periods = int(self.config.get("stale_periods", 5))
        #: Floor of the stale timeout: host scheduling jitter must not make a 1 kHz device
        #: "stale" after 5 ms of a busy Python thread (config ``stale_min_s``, default 50 ms).
        self.stale_min_s = float(self.config.get("stale_min_s", 0.05))
        self.frames: tuple[str, ...] = tuple(self.config.get("frames") or self.default_frames)
        self.heartbeat_frame: str | None = self.config.get("heartbeat", self.default_heartbeat)
        self.node_state: int | None = None  # from the node's heartbeat
        self.last_rx_s: float | None = None  # receive time of the last data frame
        self.last_heartbeat_rx_s: float | None = None
        self._routes: dict[int, Route] = {}
        self._subscribers: list[Callable[[SampleT], None]] = []
        self._logged: set[str] = set()
        self._closed = False
        self._setup()
        if self.heartbeat_frame:
            self._route(self.heartbeat_frame, ("HbState", "HbCounter"), self._decode_heartbeat,
                        kind="heartbeat", range_flag=False)
        periods = [r.clock.period_s for r in self._routes.values() if r.clock is not None]
        #: The shortest nominal period of this device's data frames (sets staleness).
        self.period_s: float = min(periods) if periods else 0.1

    # ----- hooks for subclasses -------------------------------------------------------
    def _setup(self) -> None:
        """Register the device's frames with :meth:`_route` (and read calibration)."""
        raise NotImplementedError

    def _route(
        self,
        message: str,
        suffixes: Sequence[str],
        hook: Callable[[Route, tuple[Any, ...], can.Message], None],
        *,
        kind: str = "data",
        range_flag: bool = True,
    ) -> Route:
        """Send frames of ``message`` to ``hook(route, values, msg)``; values in ``suffixes``
        order (then the out-of-range flag unless ``range_flag`` is False)."""
        codec = self.codec.message(message)
        if codec.is_extended_id:
            raise CodecError(f"{message}: extended ids are not used on this rig")
        decode = codec.decoder(find_signals(codec, suffixes), range_flag=range_flag)
        clock = None
        if kind == "data":
            clock = SampleClock(codec.period_s or 0.01)
        route = Route(codec, decode, hook, clock, kind)
        self._routes[codec.frame_id] = route
        return route

    def _decode_heartbeat(self, route: Route, values: tuple[Any, ...], msg: can.Message) -> None:
        self.health.heartbeats += 1
        self.node_state = values[0]
        self.last_heartbeat_rx_s = msg.timestamp

    # ----- public listener interface --------------------------------------------------
    @property
    def frame_ids(self) -> frozenset[int]:
        """The arbitration ids (11-bit) this driver handles."""
        return frozenset(self._routes)

    def on_message_received(self, msg: can.Message) -> None:
        try:
            if msg.is_error_frame:
                self.health.error_frames += 1
                self._note("error_frame", "error frame on the bus: %s", msg)
                return
            if msg.is_remote_frame:
                self.health.remote_frames += 1
                self._note("remote_frame", "remote frame 0x%X ignored", msg.arbitration_id)
                return
            route = None if msg.is_extended_id else self._routes.get(msg.arbitration_id)
            if route is None:
                self.health.unknown += 1
                return
        except Exception as err:  # a malformed object instead of a can.Message
            self.health.decode_errors += 1
            self._note("decode_error", "frame could not be handled: %r", err)
            return
        self._accept(route, msg)

    def _accept(self, route: Route, msg: can.Message) -> None:
        """Length check, decode and the device hook. Never raises."""
        try:
            data = msg.data
            if len(data) != route.length:
                self._wrong_length(route, data)
                return
            route.hook(route, route.decode(data), msg)
        except Exception as err:
            self._decode_failed(msg, err)

    def _wrong_length(self, route: Route, data: bytes | bytearray) -> None:
        self.health.wrong_length += 1
        self._note("wrong_length", "%s: %d bytes instead of %d", route.codec.name,
                   len(data), route.length)

    def _decode_failed(self, msg: can.Message, err: Exception) -> None:
        self.health.decode_errors += 1
        self._note("decode_error", "%s: could not decode %r: %r", self.name, msg, err)

    def on_error(self, exc: Exception) -> None:
        """Called by a Notifier when receiving failed: count and log once, never re-raise."""
        self.health.listener_errors += 1
        self._note("listener_error", "%s: receive error: %r", self.name, exc)

    def stop(self) -> None:
        """python-can's listener stop (a Notifier calls it on shutdown): same as close()."""
        self.close()

    def close(self) -> None:
        """Stop publishing; idempotent. Subclasses that send also stop sending here."""
        if self._closed:
            return
        self._closed = True
        self._close()
        self._subscribers.clear()

    def _close(self) -> None:
        """Hook: release what the subclass holds (periodic tasks)."""

    @property
    def closed(self) -> bool:
        return self._closed

    def __enter__(self) -> DeviceDriver[SampleT]:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ----- samples --------------------------------------------------------------------
    def subscribe(self, callback: Callable[[SampleT], None]) -> Callable[[], None]:
        """Call ``callback(sample)`` for every new sample; returns an unsubscribe function."""
        self._subscribers.append(callback)

        def unsubscribe() -> None:
            if callback in self._subscribers:
                self._subscribers.remove(callback)

        return unsubscribe

    def _publish(self, sample: SampleT) -> None:
        self.latest = sample
        for callback in self._subscribers:
            try:
                callback(sample)
            except Exception as err:
                self.health.subscriber_errors += 1
                self._note("subscriber_error", "%s: subscriber %r failed: %r", self.name,
                           callback, err)

    def _time(self, route: Route, counter: int, msg: can.Message) -> float | None:
        """Sample time of a data frame (counts the frame, lost and duplicate frames)."""
        health = self.health
        health.frames += 1
        rx = msg.timestamp
        self.last_rx_s = rx
        clock: SampleClock = route.clock  # type: ignore[assignment]
        if clock.t_first_s is not None and (counter - clock.last_counter) % clock.modulo == 1 \
                and (rx - clock.last_rx_s) / clock.period_s <= clock.next_max_elapsed:
            # SampleClock.update's common case (the next counter, in time), inlined
            clock.k += 1
            clock.last_counter = counter
            clock.last_rx_s = rx
            return clock.t_first_s + clock.k * clock.period_s
        timed = clock.update(counter, rx)
        if timed is None:
            health.duplicates += 1
            self._note("duplicate", "%s: repeated/out-of-order counter %d", route.codec.name,
                       counter)
            return None
        t_s, lost = timed
        if lost:
            health.lost += lost
            self._note("lost", "%s: %d frame(s) lost before counter %d", route.codec.name,
                       lost, counter)
        return t_s

    def _flag(self, out_of_range: bool, saturated: bool, status: int) -> None:
        health = self.health
        if status:
            health.status_not_ok += 1
            if status > STATUS_MAX_DEFINED:
                out_of_range = True
            elif status == STATUS_SATURATED:
                saturated = True
        if out_of_range:
            health.out_of_range += 1
            self._note("out_of_range", "%s: value out of range (status %d)", self.name, status)
        if saturated:
            health.saturated += 1
            self._note("saturated", "%s: saturated", self.name)

    # ----- health ---------------------------------------------------------------------
    @property
    def stale_timeout_s(self) -> float:
        """Seconds without a data frame after which the device is stale."""
        return max(self.stale_periods * self.period_s, self.stale_min_s)

    def is_stale(self, now_s: float) -> bool:
        """True if no data frame came for ``stale_periods`` nominal periods (at least
        ``stale_min_s``), or never."""
        last = self.last_rx_s
        stale = last is None or now_s - last > self.stale_timeout_s
        if stale and not self.health.stale:
            self.health.stale_events += 1
            self._note("stale", "%s: stale (no data for %d periods)", self.name,
                       self.stale_periods)
        self.health.stale = stale
        return stale

    def _note(self, kind: str, fmt: str, *args: object) -> None:
        """Log a problem the first time it happens (counting is the caller's job)."""
        if kind not in self._logged:
            self._logged.add(kind)
            log.warning(fmt + " (further ones counted, not logged)", *args)
