"""Raw CAN frames to calibrated channels, independently of the drivers.

The analysis recomputes every per-step number from the raw frames of a recording, so it does
not reuse the drivers' codec: frames are grouped by id into arrays and each DBC signal is
unpacked for all frames at once (little-endian signals vectorised with numpy; others through
cantools frame by frame). Sample times are rebuilt by the drivers' own algorithm
(``drivers.sample_clock.SampleClock``, vectorised; ARCHITECTURE.md, Time): the rolling 8-bit counter is
unwrapped and ``t_s = t_first + k * period`` with the period from the DBC's
``GenMsgCycleTime``, the receive times trusted across a silence longer than a counter wrap. Calibration comes from the rig config's ``calibration`` section.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from rig.errors import ConfigError

Array = NDArray[np.float64]


@dataclass(slots=True)
class FrameArrays:
    """All frames of one arbitration id: host timestamps and the 8 data bytes."""

    arbitration_id: int
    timestamp_s: Array
    data: NDArray[np.uint8]          # shape (n, 8), zero-padded


class FrameCollector:
    """Accumulates frames into :class:`FrameArrays` per id: structured batches from the
    recording reader (numpy, no object per frame) or single ``can.Message`` objects."""

    def __init__(self, ids: Iterable[int] | None = None) -> None:
        self._wanted = set(ids) if ids is not None else None
        self._times: dict[int, list[Array]] = {}
        self._data: dict[int, list[NDArray[np.uint8]]] = {}
        self._single_times: dict[int, list[float]] = {}
        self._single_data: dict[int, bytearray] = {}
        self.count = 0

    def add_batch(self, batch: Any) -> None:
        """Add a structured array of frames (``rig.recording.reader.frame_dtype``: timestamp,
        arbitration_id, flags, dlc, data), the recording reader's fast path."""
        from rig.recording.reader import FRAME_FLAGS

        bad = FRAME_FLAGS["is_error_frame"] | FRAME_FLAGS["is_remote_frame"]
        batch = batch[(batch["flags"] & bad) == 0]
        ids = batch["arbitration_id"]
        for arb in np.unique(ids):
            arb = int(arb)
            if self._wanted is not None and arb not in self._wanted:
                continue
            sel = batch[ids == arb]
            self._times.setdefault(arb, []).append(np.array(sel["timestamp"], dtype=float))
            self._data.setdefault(arb, []).append(np.array(sel["data"], dtype=np.uint8))
            self.count += len(sel)

    def add(self, msg: Any) -> None:
        """Add one ``can.Message``."""
        arb = msg.arbitration_id
        if self._wanted is not None and arb not in self._wanted:
            return
        if msg.is_error_frame or msg.is_remote_frame:
            return
        self._single_times.setdefault(arb, []).append(msg.timestamp)
        payload = bytes(msg.data[:8])
        self._single_data.setdefault(arb, bytearray()).extend(payload + bytes(8 - len(payload)))
        self.count += 1

    def arrays(self) -> dict[int, FrameArrays]:
        """The frames of each id in arrival order (batches first, then single messages)."""
        out = {}
        for arb in set(self._times) | set(self._single_times):
            times = self._times.pop(arb, [])     # the collector hands its frames over
            data = self._data.pop(arb, [])
            if arb in self._single_times:
                times.append(np.asarray(self._single_times.pop(arb), dtype=float))
                data.append(np.frombuffer(bytes(self._single_data.pop(arb)),
                                          dtype=np.uint8).reshape(-1, 8))
            out[arb] = FrameArrays(arb, np.concatenate(times), np.concatenate(data))
            del times, data
        return out


def decode_signals(message: Any, frames: FrameArrays,
                   names: Iterable[str] | None = None) -> dict[str, Array]:
    """The signals of the cantools ``message`` (all, or those in ``names``) for all frames, as
    float arrays (raw * scale + offset, no choices)."""
    n = frames.data.shape[0]
    words = np.ascontiguousarray(frames.data).view("<u8").reshape(n)
    out: dict[str, Array] = {}
    slow = []
    wanted = set(names) if names is not None else None
    for sig in message.signals:
        if wanted is not None and sig.name not in wanted:
            continue
        if sig.byte_order != "little_endian" or sig.is_float or sig.is_multiplexer \
                or sig.multiplexer_ids:
            slow.append(sig)
            continue
        mask = np.uint64((1 << sig.length) - 1)
        raw = ((words >> np.uint64(sig.start)) & mask).astype(np.int64)
        if sig.is_signed:
            raw = np.where(raw >= (1 << (sig.length - 1)), raw - (1 << sig.length), raw)
        out[sig.name] = raw.astype(float) * float(sig.scale) + float(sig.offset)
    if slow:
        rows = [message.decode(bytes(row[: message.length]), decode_choices=False, scaling=True)
                for row in frames.data]
        for sig in slow:
            out[sig.name] = np.array([float(r.get(sig.name, np.nan)) for r in rows])
    return out


def device_times(counter: Array, timestamp_s: Array, period_s: float
                 ) -> tuple[Array, NDArray[np.bool_]]:
    """Sample times from the rolling 8-bit counter by the drivers' own algorithm
    (:meth:`drivers.sample_clock.SampleClock.update_many`: ``t_first + k * period``, the receive times
    trusted across a silence of more than a counter wrap). Returns ``(t_s, kept)``: ``kept``
    marks the frames the drivers time (repeated or out-of-order counters are dropped)."""
    from drivers.sample_clock import SampleClock

    times, kept = SampleClock(period_s).update_many(counter, timestamp_s)
    return np.asarray(times, dtype=float), np.asarray(kept, dtype=bool)


@dataclass(slots=True)
class Channels:
    """Calibrated signals of a recording, each with its device sample times (s)."""

    dyn_t_s: Array = field(default_factory=lambda: np.zeros(0))
    fz_N: Array = field(default_factory=lambda: np.zeros(0))
    mz_Nm: Array = field(default_factory=lambda: np.zeros(0))
    fx_N: Array = field(default_factory=lambda: np.zeros(0))
    fy_N: Array = field(default_factory=lambda: np.zeros(0))
    fxy_t_s: Array = field(default_factory=lambda: np.zeros(0))
    bottom_t_s: Array = field(default_factory=lambda: np.zeros(0))
    bottom_speed_rad_s: Array = field(default_factory=lambda: np.zeros(0))
    bottom_angle_rad: Array = field(default_factory=lambda: np.zeros(0))
    top_t_s: Array = field(default_factory=lambda: np.zeros(0))
    top_speed_rad_s: Array = field(default_factory=lambda: np.zeros(0))
    eddy_t_s: Array = field(default_factory=lambda: np.zeros(0))
    eddy_x_m: Array = field(default_factory=lambda: np.zeros(0))
    eddy_y_m: Array = field(default_factory=lambda: np.zeros(0))
    lvdt_t_s: Array = field(default_factory=lambda: np.zeros(0))
    lvdt_position_m: Array = field(default_factory=lambda: np.zeros(0))
    cmd_t_s: Array = field(default_factory=lambda: np.zeros(0))
    cmd_speed_rpm: Array = field(default_factory=lambda: np.zeros(0))
    cmd_enable: Array = field(default_factory=lambda: np.zeros(0))
    frames_used: int = 0

    @property
    def periods_s(self) -> dict[str, float]:
        return {name: _period(getattr(self, f"{name}_t_s")) for name in
                ("dyn", "bottom", "top", "eddy", "lvdt")}


def _period(t: Array) -> float:
    return float(np.median(np.diff(t))) if t.size > 1 else float("nan")


def _cal(calibration: Mapping[str, Any], device: str, key: str, file: str) -> float:
    section = calibration.get(device)
    if not isinstance(section, Mapping) or key not in section:
        raise ConfigError(file, f"calibration.{device}.{key}", "a number", "nothing")
    value = section[key]
    if isinstance(value, bool) or not isinstance(value, (int, float)) or value == 0 and \
            key.endswith(("_per_N", "_per_Nm", "_per_rev")):
        raise ConfigError(file, f"calibration.{device}.{key}", "a non-zero number", value)
    return float(value)


def _cycle_time_s(message: Any) -> float:
    """Nominal period of a message from the DBC's ``GenMsgCycleTime`` (ms)."""
    if not message.cycle_time:
        raise ConfigError("DBC", f"{message.name}.GenMsgCycleTime", "a cycle time > 0 ms",
                          message.cycle_time)
    return float(message.cycle_time) / 1000.0


#: the DBC messages the analysis reads (frames_to_channels also decodes DYN_FXY when given;
#: the lateral forces are not used, so they are not collected)
ANALYSED_MESSAGES = ("DYN_FZMZ", "ENC_TOP", "ENC_BOT", "EDDY_XY", "LVDT", "MOTOR_CMD")


def frames_to_channels(frames: dict[int, FrameArrays], db: Any,
                       rig_config: Mapping[str, Any], file: str = "rig.yaml") -> Channels:
    """Decode and calibrate the frames of the rig's devices (DBC message names of
    ARCHITECTURE.md). Missing devices leave empty arrays. Consumes ``frames`` (each id is
    removed once decoded, so that a long recording is not held twice)."""
    calibration = rig_config.get("calibration", {})
    if not isinstance(calibration, Mapping):
        raise ConfigError(file, "calibration", "a mapping", calibration)
    ch = Channels()

    def decoded(name: str, counter: str | None, *signal_names: str
                ) -> tuple[dict[str, Array], Array] | None:
        """Signals and sample times (device times from ``counter``, else host times) of
        message ``name``; None when the recording has none of its frames."""
        msg = db.get_message_by_name(name)
        arrays = frames.pop(msg.frame_id, None)   # decoded once, then let go (memory)
        if arrays is None or not arrays.data.shape[0]:
            return None
        signals = decode_signals(msg, arrays, (*signal_names, *([counter] if counter else [])))
        ch.frames_used += arrays.data.shape[0]
        if counter is None:
            return signals, arrays.timestamp_s
        times, kept = device_times(signals[counter], arrays.timestamp_s, _cycle_time_s(msg))
        if not kept.all():
            signals = {k: v[kept] for k, v in signals.items()}
        return signals, times

    def linear(value: Array, device: str, axis: str) -> Array:
        """``gain * value + offset`` with ``<axis>gain_m_per_V`` / ``<axis>offset_m``."""
        return value * _cal(calibration, device, f"{axis}gain_m_per_V", file) \
            + _cal(calibration, device, f"{axis}offset_m", file)

    got = decoded("DYN_FZMZ", "Dyn_FzMz_Counter", "Dyn_FzCharge", "Dyn_MzCharge")
    if got:
        s, ch.dyn_t_s = got
        ch.fz_N = s["Dyn_FzCharge"] / _cal(calibration, "dynamometer", "fz_pC_per_N", file)
        ch.mz_Nm = s["Dyn_MzCharge"] / _cal(calibration, "dynamometer", "mz_pC_per_Nm", file)
    got = decoded("DYN_FXY", "Dyn_Fxy_Counter", "Dyn_FxCharge", "Dyn_FyCharge")
    if got:
        s, ch.fxy_t_s = got
        ch.fx_N = s["Dyn_FxCharge"] / _cal(calibration, "dynamometer", "fx_pC_per_N", file)
        ch.fy_N = s["Dyn_FyCharge"] / _cal(calibration, "dynamometer", "fy_pC_per_N", file)
    got = decoded("ENC_TOP", "EncTop_Counter", "EncTop_Speed")
    if got:
        s, ch.top_t_s = got
        ch.top_speed_rad_s = s["EncTop_Speed"]
    got = decoded("ENC_BOT", "EncBot_Counter", "EncBot_Speed", "EncBot_Count")
    if got:
        s, ch.bottom_t_s = got
        ch.bottom_speed_rad_s = s["EncBot_Speed"]
        cpr = _cal(calibration, "bottom_encoder", "counts_per_rev", file)
        steps = np.diff(s["EncBot_Count"]) % 65536          # unwrap the 16-bit count
        steps = np.where(steps >= 32768, steps - 65536, steps)
        counts = np.concatenate([[0.0], np.cumsum(steps)])
        ch.bottom_angle_rad = (s["EncBot_Count"][0] + counts) * 2 * np.pi / cpr
    got = decoded("EDDY_XY", "Eddy_Counter", "Eddy_XVoltage", "Eddy_YVoltage")
    if got:
        s, ch.eddy_t_s = got
        ch.eddy_x_m = linear(s["Eddy_XVoltage"], "eddy_probes", "x_")
        ch.eddy_y_m = linear(s["Eddy_YVoltage"], "eddy_probes", "y_")
    got = decoded("LVDT", "Lvdt_Counter", "Lvdt_Voltage")
    if got:
        s, ch.lvdt_t_s = got
        ch.lvdt_position_m = linear(s["Lvdt_Voltage"], "lvdt", "")
    got = decoded("MOTOR_CMD", None, "MotorCmd_TargetSpeed", "MotorCmd_Enable")
    if got:
        s, ch.cmd_t_s = got
        ch.cmd_speed_rpm = s["MotorCmd_TargetSpeed"]
        ch.cmd_enable = s["MotorCmd_Enable"]
    return ch


def window(t: Array, *values: Array, start_s: float, end_s: float) -> tuple[Array, ...]:
    """The samples with ``start_s <= t < end_s`` of ``t`` and each of ``values`` (the TOB
    runner's half-open averaging window)."""
    if t.size == 0:
        return (t,) + tuple(values)
    i0 = int(np.searchsorted(t, start_s, side="left"))
    i1 = int(np.searchsorted(t, end_s, side="left"))
    return (t[i0:i1],) + tuple(v[i0:i1] for v in values)
