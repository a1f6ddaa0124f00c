"""``DriverSet``: the one listener of a bus, dispatching frames by id to the device drivers."""

from __future__ import annotations

import logging
from collections.abc import Iterator, Mapping
from dataclasses import asdict, dataclass
from typing import Any

import can
import numpy as np

from drivers.base import DeviceDriver, Route
from drivers.batches import FrameBatch
from drivers.chunks import ChunkDecoder
from drivers.devices import (
    BottomEncoderDriver,
    DynamometerDriver,
    EddyProbeDriver,
    LoadCellDriver,
    LvdtDriver,
    TopEncoderDriver,
)
from drivers.errors import DriverError
from drivers.motor import MotorDriver

log = logging.getLogger("drivers")

#: The driver class of each device name of rig.yaml ``devices``.
DRIVER_CLASSES: dict[str, type[DeviceDriver[Any]]] = {
    "motor": MotorDriver,
    "dynamometer": DynamometerDriver,
    "top_encoder": TopEncoderDriver,
    "bottom_encoder": BottomEncoderDriver,
    "eddy_probes": EddyProbeDriver,
    "lvdt": LvdtDriver,
    "load_cell": LoadCellDriver,
}


def device_config(rig_config: Mapping[str, Any], device: str) -> dict[str, Any]:
    """The config dict one driver is handed, cut from the rig.yaml mapping."""
    try:
        section = dict(rig_config["devices"][device])
    except (KeyError, TypeError):
        raise DriverError(f"rig config has no devices.{device}") from None
    section["name"] = device
    section["stale_periods"] = rig_config.get("stale_periods", 5)
    section["calibration"] = dict((rig_config.get("calibration") or {}).get(device) or {})
    section["limits"] = dict(rig_config.get("limits") or {})
    return section


class _Row:
    """One row of a :class:`FrameBatch` as the per-frame hooks read a received frame (its
    ``timestamp``; reused from row to row: the hooks keep values, never the frame; id and
    payload are filled in for an error report only)."""

    __slots__ = ("arbitration_id", "data", "timestamp")

    is_extended_id = False
    is_remote_frame = False
    is_error_frame = False
    is_rx = True

    def __init__(self) -> None:
        self.timestamp = 0.0
        self.arbitration_id = 0
        self.data = b""

    def __repr__(self) -> str:
        return f"frame 0x{self.arbitration_id:X} at {self.timestamp:.6f} s: {self.data.hex()}"


@dataclass(slots=True)
class BusHealth:
    """Frames the set itself accounts for (no driver owns them)."""

    received: int = 0
    unknown: int = 0
    error_frames: int = 0
    remote_frames: int = 0
    listener_errors: int = 0


class DriverSet(can.Listener):
    """Dispatches each frame to the driver owning its id; counts the rest itself.

    Every frame received is counted exactly once: in ``health`` (unknown, error and remote
    frames) or in one driver's health categories, so :meth:`accounted` equals
    ``health.received``.
    """

    def __init__(self, drivers: Mapping[str, DeviceDriver[Any]]) -> None:
        self.drivers: dict[str, DeviceDriver[Any]] = dict(drivers)
        self.health = BusHealth()
        # id -> (the owning driver, its route): precomputed dispatch of the hot path
        self._routes: dict[int, tuple[DeviceDriver[Any], Route]] = {}
        owners: dict[int, DeviceDriver[Any]] = {}
        for driver in self.drivers.values():
            for frame_id, route in driver._routes.items():
                if frame_id in owners:
                    raise DriverError(f"frame 0x{frame_id:X} claimed by both "
                                      f"{owners[frame_id].name} and {driver.name}")
                owners[frame_id] = driver
                self._routes[frame_id] = (driver, route)
        self._logged: set[str] = set()
        self._closed = False
        self._chunks: ChunkDecoder | None = None

    @classmethod
    def from_config(cls, bus: can.BusABC | None, db: Any,
                    rig_config: Mapping[str, Any]) -> DriverSet:
        """One driver per device of the rig.yaml mapping ``rig_config`` (``RigConfig.raw``)."""
        drivers: dict[str, DeviceDriver[Any]] = {}
        for device in rig_config.get("devices") or {}:
            driver_class = DRIVER_CLASSES.get(device)
            if driver_class is None:
                raise DriverError(f"no driver for device {device!r}")
            drivers[device] = driver_class(bus, db, device_config(rig_config, device))
        return cls(drivers)

    # ----- access ---------------------------------------------------------------------
    def __getitem__(self, device: str) -> DeviceDriver[Any]:
        return self.drivers[device]

    def __contains__(self, device: object) -> bool:
        return device in self.drivers

    def __iter__(self) -> Iterator[DeviceDriver[Any]]:
        return iter(self.drivers.values())

    @property
    def motor(self) -> MotorDriver:
        return self.drivers["motor"]  # type: ignore[return-value]

    @property
    def dynamometer(self) -> DynamometerDriver:
        return self.drivers["dynamometer"]  # type: ignore[return-value]

    @property
    def top_encoder(self) -> TopEncoderDriver:
        return self.drivers["top_encoder"]  # type: ignore[return-value]

    @property
    def bottom_encoder(self) -> BottomEncoderDriver:
        return self.drivers["bottom_encoder"]  # type: ignore[return-value]

    @property
    def eddy_probes(self) -> EddyProbeDriver:
        return self.drivers["eddy_probes"]  # type: ignore[return-value]

    @property
    def lvdt(self) -> LvdtDriver:
        return self.drivers["lvdt"]  # type: ignore[return-value]

    @property
    def load_cell(self) -> LoadCellDriver:
        return self.drivers["load_cell"]  # type: ignore[return-value]

    # ----- listener -------------------------------------------------------------------
    def on_message_received(self, msg: can.Message) -> None:
        # (no check per frame of the compiled chunk decoder: while it holds the drivers'
        # state, _receive_released is this instance's on_message_received)
        health = self.health
        health.received += 1
        try:
            if msg.is_error_frame:
                health.error_frames += 1
                self._note("error_frame", "error frame on the bus: %s", msg)
                return
            if msg.is_remote_frame:
                health.remote_frames += 1
                self._note("remote_frame", "remote frame 0x%X ignored", msg.arbitration_id)
                return
            entry = None if msg.is_extended_id else self._routes.get(msg.arbitration_id)
        except Exception as err:  # not a can.Message
            health.unknown += 1
            self._note("bad_object", "not a CAN frame: %r", err)
            return
        if entry is None:
            health.unknown += 1
            self._note("unknown", "frame 0x%X not in the rig's database", msg.arbitration_id)
            return
        # DeviceDriver._accept, inlined (one call less per frame)
        driver, route = entry
        try:
            data = msg.data
            if len(data) != route.length:
                driver._wrong_length(route, data)
                return
            route.hook(route, route.decode(data), msg)
        except Exception as err:
            driver._decode_failed(msg, err)

    def on_frame_batch(self, frames: FrameBatch) -> None:
        """The columnar :meth:`on_message_received` (11-bit data frames in arrival order).

        A batch of at least :attr:`vector_min_frames` frames is decoded per id with the
        codecs' batch decoders (:meth:`_on_columns`); a smaller one (the accelerated
        session's 10 ms chunks hold about 40 frames, too few for numpy to pay) with one
        compiled call (:mod:`drivers.chunks`, :meth:`_on_chunk`), or, with
        :attr:`compiled_chunks` off, frame by frame with the per-frame decoders, straight
        from the arrays, without a ``can.Message`` (:meth:`_on_rows`). All give the same
        samples and health counts (tested)."""
        n = len(frames)
        if n == 0:
            return
        if n >= self.vector_min_frames:
            self._release_chunks()
            self._on_columns(frames)
        elif self.compiled_chunks:
            self._on_chunk(frames)
        else:
            self._release_chunks()
            self._on_rows(frames)

    #: the smallest batch decoded with numpy (measured: below ~200 frames the per-frame
    #: decoders are faster)
    vector_min_frames = 256
    #: smaller batches: one compiled call per batch (:mod:`drivers.chunks`), the frames it
    #: does not take per frame; False: every frame per frame
    compiled_chunks = True

    def _on_chunk(self, frames: FrameBatch) -> None:
        """A small batch through the compiled chunk decoder, the rest per frame."""
        chunks = self._chunks
        try:
            if chunks is None:  # (imports numba and loads, or compiles, the loop)
                chunks = self._chunks = ChunkDecoder(self._routes)
            done = chunks.run(frames)
        except Exception as err:  # nothing was handled: all of it per frame, from now on
            self._release_chunks()  # (the loop raises before it starts, as numba does)
            self.compiled_chunks = False
            self._note("chunk_decoder", "compiled chunk decoding failed (per frame from now "
                       "on): %r", err)
            self._on_rows(frames)
            return
        # the compiled loop holds the drivers' state now (run takes it): a frame handed in
        # per frame gives it back first
        vars(self)["on_message_received"] = self._receive_released
        self.health.received += done
        chunks.deliver(done)
        if done < len(frames):
            self._release_chunks()
            self._on_rows(frames.take(slice(done, len(frames))))

    def _receive_released(self, msg: can.Message) -> None:
        """:meth:`on_message_received` while the compiled chunk decoder holds the drivers'
        state (set as this instance's attribute then): the state back first, then the frame
        (and the method itself is the listener again)."""
        self._release_chunks()
        self.on_message_received(msg)

    def _release_chunks(self) -> None:
        """The drivers' state back from the compiled chunk decoder (if it holds it), and the
        plain :meth:`on_message_received` the listener again."""
        vars(self).pop("on_message_received", None)
        if self._chunks is not None:
            self._chunks.release()

    def _on_rows(self, frames: FrameBatch) -> None:
        """Frame by frame: the same work as :meth:`on_message_received` per frame."""
        self.health.received += len(frames)
        row = _Row()
        routes = self._routes
        data = frames.data.tobytes()
        offset = 0
        for t, frame_id, dlc in zip(frames.timestamp.tolist(), frames.arbitration_id.tolist(),
                                    frames.dlc.tolist()):
            payload = data[offset: offset + dlc]
            offset += 8
            entry = routes.get(frame_id)
            if entry is None:
                self.health.unknown += 1
                self._note("unknown", "frame 0x%X not in the rig's database", frame_id)
                continue
            driver, route = entry
            row.timestamp = t  # all a hook reads of the frame
            try:
                if dlc != route.length:
                    driver._wrong_length(route, payload)
                    continue
                route.hook(route, route.decode(payload), row)  # type: ignore[arg-type]
            except Exception as err:
                row.arbitration_id, row.data = frame_id, payload
                driver._decode_failed(row, err)  # type: ignore[arg-type]

    def _on_columns(self, frames: FrameBatch) -> None:
        """Per id, with the codecs' batch decoders and the drivers' batch hooks."""
        n = len(frames)
        self.health.received += n
        ids = frames.arbitration_id
        order = np.argsort(ids, kind="stable")
        ordered = frames.take(order)
        sorted_ids = ordered.arbitration_id
        cuts = (np.flatnonzero(sorted_ids[1:] != sorted_ids[:-1]) + 1).tolist()
        touched: list[DeviceDriver[Any]] = []
        routes = self._routes
        for start, end in zip([0] + cuts, cuts + [n]):
            entry = routes.get(int(sorted_ids[start]))
            if entry is None:
                self.health.unknown += end - start
                self._note("unknown", "frame 0x%X not in the rig's database",
                           int(sorted_ids[start]))
                continue
            driver, route = entry
            driver._accept_batch(route, ordered.take(slice(start, end)), order[start:end])
            if driver not in touched:
                touched.append(driver)
        for driver in touched:
            driver._end_batch()

    def on_error(self, exc: Exception) -> None:
        """A Notifier's receive error: counted and logged once, never re-raised."""
        self.health.listener_errors += 1
        self._note("listener_error", "receive error: %r", exc)

    def stop(self) -> None:
        self.close()

    def close(self) -> None:
        """Close every driver (the motor sends its last zero command); idempotent."""
        if self._closed:
            return
        self._closed = True
        self._release_chunks()
        errors = []
        for driver in self.drivers.values():
            try:
                driver.close()
            except Exception as err:  # keep closing the others
                errors.append(err)
        if errors:
            log.warning("closing drivers: %r", errors)

    def __enter__(self) -> DriverSet:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ----- health ---------------------------------------------------------------------
    def accounted(self) -> int:
        """Frames accounted in the set's and the drivers' category counters."""
        own = self.health.unknown + self.health.error_frames + self.health.remote_frames
        return own + sum(d.health.received for d in self.drivers.values())

    def report(self, now_s: float | None = None) -> dict[str, Any]:
        """Health of the bus and of each driver as plain dicts (updates staleness if now_s)."""
        devices = {}
        for name, driver in self.drivers.items():
            if now_s is not None:
                driver.is_stale(now_s)
            devices[name] = driver.health.as_dict()
        return {"bus": asdict(self.health), "devices": devices}

    def _note(self, kind: str, fmt: str, *args: object) -> None:
        if kind not in self._logged:
            self._logged.add(kind)
            log.warning(fmt + " (further ones counted, not logged)", *args)
