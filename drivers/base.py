"""The base device driver: a python-can listener that decodes, times and health-tracks frames.

Template (as python-can's ``BusABC.recv`` / ``_recv_internal``): the public
:meth:`DeviceDriver.on_message_received` is written once here; subclasses register their
frames in :meth:`DeviceDriver._setup` with :meth:`DeviceDriver._route` and implement one
private ``_decode_*`` hook per frame, which gets its route, the decoded values tuple and the
message.

Every frame a driver receives lands in exactly one category of its
:class:`drivers.health.DriverHealth`; sample times come from :mod:`drivers.sample_clock`.
Nothing escapes a listener: problems are counted and logged once per kind.

Columnar path (the accelerated simulated rig): :meth:`DeviceDriver.on_frame_batch` takes the
frames of one driver as arrays (:class:`drivers.batches.FrameBatch`), each route decodes its rows with the
codec's batch decoder and its ``batch_hook``, and samples go out as one :class:`SampleBatch`
per hook call (:class:`drivers.batches.SampleBatch`, columns by field name). Subscribers that gave ``on_batch`` get the batch;
the others get the samples one by one, so a subscriber sees every sample on either path.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable, Mapping, Sequence
from typing import Any, ClassVar, Generic, TypeVar

import can
import numpy as np

from drivers.batches import FrameBatch, SampleBatch
from drivers.codec import Codec, CodecError, MessageCodec
from drivers.health import DriverHealth
from drivers.sample_clock import SampleClock

log = logging.getLogger("drivers")

#: Device status values of every data frame's ``*_Status`` signal.
STATUS_OK, STATUS_WARNING, STATUS_SENSOR_FAULT, STATUS_SATURATED, STATUS_CALIBRATING = range(5)
STATUS_MAX_DEFINED = STATUS_CALIBRATING

SampleT = TypeVar("SampleT")


class Route:
    """How a driver handles one frame id: expected length, decoder, hook, sample clock."""

    __slots__ = ("batch_decode", "batch_hook", "clock", "codec", "decode", "hook", "kind",
                 "length", "range_flag", "signals")

    def __init__(
        self,
        codec: MessageCodec,
        decode: Callable[[bytes | bytearray], tuple[Any, ...]],
        hook: Callable[[Route, tuple[Any, ...], can.Message], None],
        clock: SampleClock | None,
        kind: str,
        signals: Sequence[str] = (),
        range_flag: bool = True,
    ) -> None:
        self.codec = codec
        #: the signals ``decode`` returns, in order (then the range flag if ``range_flag``)
        self.signals = tuple(signals)
        self.range_flag = range_flag
        self.length = codec.length
        self.decode = decode
        self.hook = hook
        self.clock = clock
        self.kind = kind  # "data" | "heartbeat" | "command"
        #: columnar twins: ``batch_decode(payloads)`` and ``batch_hook(route, values, frames)``
        #: (None: the rows go through ``hook`` one by one)
        self.batch_decode: Callable[[Any], tuple[Any, ...]] | None = None
        self.batch_hook: Callable[[Route, tuple[Any, ...], FrameBatch], None] | None = None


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
        # the last sample published, or the last batch (latest is then its last sample, made
        # when asked for: most batches are never looked at); one slot, one store a sample
        self._latest: SampleT | SampleBatch[SampleT] | None = None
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
        #: ``(callback, on_batch or None)`` of every subscriber, for :meth:`_publish_batch`
        self._batch_subscribers: list[tuple[Callable[[SampleT], None],
                                            Callable[[SampleBatch[SampleT]], None] | None]] = []
        self._logged: set[str] = set()
        self._closed = False
        self._setup()
        if self.heartbeat_frame:
            self._route(self.heartbeat_frame, ("HbState", "HbCounter"), self._decode_heartbeat,
                        kind="heartbeat", range_flag=False, batch_hook=self._batch_heartbeat)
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
        batch_hook: Callable[[Route, tuple[Any, ...], FrameBatch], None] | None = None,
    ) -> Route:
        """Send frames of ``message`` to ``hook(route, values, msg)``; values in ``suffixes``
        order (then the out-of-range flag unless ``range_flag`` is False). ``batch_hook``
        (optional) is the columnar twin: ``batch_hook(route, arrays, frames)``."""
        codec = self.codec.message(message)
        if codec.is_extended_id:
            raise CodecError(f"{message}: extended ids are not used on this rig")
        names = find_signals(codec, suffixes)
        decode = codec.decoder(names, range_flag=range_flag)
        clock = None
        if kind == "data":
            clock = SampleClock(codec.period_s or 0.01)
        route = Route(codec, decode, hook, clock, kind, names, range_flag)
        if batch_hook is not None:
            route.batch_decode = codec.batch_decoder(names, range_flag=range_flag)
            route.batch_hook = batch_hook
        self._routes[codec.frame_id] = route
        return route

    def _decode_heartbeat(self, route: Route, values: tuple[Any, ...], msg: can.Message) -> None:
        self.health.heartbeats += 1
        self.node_state = values[0]
        self.last_heartbeat_rx_s = msg.timestamp

    # ----- the compiled chunk decoder (drivers.chunks) ---------------------------------
    def _chunk_rule(self, route: Route) -> tuple[int, tuple[float, ...], Any] | None:
        """The compiled rule of ``route``'s frames: ``(kind, constants, sample class)`` (kinds
        and what they compute: :mod:`drivers.chunks`), or None: always per frame."""
        from drivers.chunks import K_HB

        return (K_HB, (), None) if route.kind == "heartbeat" else None

    def _chunk_take(self, route: Route, state: Any) -> None:
        """Hook: this route's device state into the compiled loop's ``state`` row."""

    def _chunk_release(self, route: Route, state: list[float]) -> None:
        """Hook: the device state back from the compiled loop's row (see :meth:`_chunk_take`)."""

    def _batch_heartbeat(self, route: Route, values: tuple[Any, ...], frames: FrameBatch) -> None:
        self.health.heartbeats += len(frames)
        self.node_state = int(values[0][-1])
        self.last_heartbeat_rx_s = float(frames.timestamp[-1])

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

    def on_frame_batch(self, frames: FrameBatch) -> None:
        """The columnar :meth:`on_message_received`: every frame of ``frames`` (11-bit data
        frames, arrival order), grouped by id; ids not of this driver are counted unknown."""
        ids = frames.arbitration_id
        for frame_id, route in self._routes.items():
            rows = np.flatnonzero(ids == frame_id)
            if rows.size:
                self._accept_batch(route, frames.take(rows), rows)
        mine = np.isin(ids, list(self._routes))
        self.health.unknown += int(mine.size - np.count_nonzero(mine))
        self._end_batch()

    def _end_batch(self) -> None:
        """Hook: called after every route of a batch was handled (in id order)."""

    def _accept_batch(self, route: Route, frames: FrameBatch, positions: Any) -> None:
        """The frames of one route (``positions``: their rows in the whole batch, ascending):
        length check, batch decode and the batch hook; per frame where there is no batch
        hook or a length is wrong. Never raises."""
        try:
            batch_hook = route.batch_hook
            good = frames.dlc == route.length
            if batch_hook is None or not bool(good.all()):
                bad = ~good if batch_hook is not None else np.ones(len(frames), dtype=bool)
                for msg in frames.take(np.flatnonzero(bad)).messages():
                    self._accept(route, msg)
                if batch_hook is None or not bool(good.any()):
                    return
                keep = np.flatnonzero(good)
                frames, positions = frames.take(keep), positions[keep]
            assert route.batch_decode is not None
            values = route.batch_decode(frames.data)
            if self._wants_positions:
                batch_hook(route, values + (positions,), frames)
            else:
                batch_hook(route, values, frames)
        except Exception as err:
            self._decode_failed(frames, err)  # type: ignore[arg-type]

    #: True for a driver whose batch hooks get the frames' positions as a last value
    _wants_positions: ClassVar[bool] = False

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
        self._batch_subscribers.clear()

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
    def subscribe(
        self,
        callback: Callable[[SampleT], None],
        *,
        on_batch: Callable[[SampleBatch[SampleT]], None] | None = None,
    ) -> Callable[[], None]:
        """Call ``callback(sample)`` for every new sample; returns an unsubscribe function.

        With ``on_batch``, samples decoded as a batch (the columnar path) reach
        ``on_batch(batch)`` instead, as one :class:`SampleBatch`; either way every sample
        is seen once, in order."""
        self._subscribers.append(callback)
        entry = (callback, on_batch)
        self._batch_subscribers.append(entry)

        def unsubscribe() -> None:
            if callback in self._subscribers:
                self._subscribers.remove(callback)
            if entry in self._batch_subscribers:
                self._batch_subscribers.remove(entry)

        return unsubscribe

    @property
    def latest(self) -> SampleT | None:
        """The last sample published (None before the first)."""
        latest = self._latest
        if isinstance(latest, SampleBatch):
            latest = self._latest = latest.sample(-1)
        return latest

    @latest.setter
    def latest(self, sample: SampleT | None) -> None:
        self._latest = sample

    def _publish_batch(self, batch: SampleBatch[SampleT]) -> None:
        """Publish the samples of ``batch`` (at least one): batch subscribers get it whole,
        the others sample by sample."""
        self._latest = batch
        samples: list[SampleT] | None = None
        for callback, on_batch in self._batch_subscribers:
            try:
                if on_batch is not None:
                    on_batch(batch)
                else:
                    if samples is None:
                        samples = batch.samples()
                    for sample in samples:
                        callback(sample)
            except Exception as err:
                self.health.subscriber_errors += 1
                self._note("subscriber_error", "%s: subscriber %r failed: %r", self.name,
                           on_batch or callback, err)

    def _publish(self, sample: SampleT) -> None:
        self._latest = sample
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

    def _time_many(self, route: Route, counters: Any, rx_s: Any) -> tuple[Any, Any]:
        """:meth:`_time` of a batch: ``(t_s of the kept frames, kept mask)`` (counts frames,
        lost and duplicate frames), through :meth:`SampleClock.update_many`."""
        health = self.health
        n = int(counters.shape[0])
        health.frames += n
        self.last_rx_s = float(rx_s[-1])
        clock: SampleClock = route.clock  # type: ignore[assignment]
        first = clock.t_first_s is None
        k0 = 0 if first else clock.k
        times, kept = clock.update_many(counters, rx_s)
        n_kept = int(times.shape[0])
        if n_kept < n:
            health.duplicates += n - n_kept
            self._note("duplicate", "%s: repeated/out-of-order counter", route.codec.name)
        lost = clock.k - k0 - n_kept + (1 if first else 0)
        if lost > 0:
            health.lost += lost
            self._note("lost", "%s: %d frame(s) lost", route.codec.name, lost)
        return times, kept

    def _timed_batch(self, route: Route, values: tuple[Any, ...], frames: FrameBatch,
                     counter_index: int) -> tuple[Any, Any, tuple[Any, ...]] | None:
        """A data route's batch after :meth:`_time_many`: ``(t_s, rx_s, values)`` of the
        frames kept (repeated counters dropped, as per frame), None if none is."""
        rx = frames.timestamp
        t_s, kept = self._time_many(route, values[counter_index], rx)
        if t_s.shape[0] == 0:
            return None
        if t_s.shape[0] < kept.shape[0]:
            rx = rx[kept]
            values = tuple(v[kept] for v in values)
        return t_s, rx, values

    def _flag_many(self, out_of_range: Any, saturated: Any, status: Any) -> None:
        """:meth:`_flag` of a batch (bool arrays, or None for none saturated)."""
        health = self.health
        bad = status != 0
        n_bad = int(np.count_nonzero(bad))
        if n_bad:
            health.status_not_ok += n_bad
            out_of_range = out_of_range | (status > STATUS_MAX_DEFINED)
            sat = status == STATUS_SATURATED
            saturated = sat if saturated is None else saturated | sat
        n_oor = int(np.count_nonzero(out_of_range))
        if n_oor:
            health.out_of_range += n_oor
            self._note("out_of_range", "%s: value out of range", self.name)
        n_sat = 0 if saturated is None else int(np.count_nonzero(saturated))
        if n_sat:
            health.saturated += n_sat
            self._note("saturated", "%s: saturated", self.name)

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
