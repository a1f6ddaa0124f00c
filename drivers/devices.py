"""Sensor drivers of the rig: dynamometer, encoders, eddy probes, LVDT, load cell.

Each decodes its frames (see ``config/aberdeen.dbc``), applies the calibration of rig.yaml
and publishes slotted samples with SI fields whose names carry units. Sample times ``t_s``
come from the device counters (see :class:`drivers.sample_clock.SampleClock`), ``rx_time_s`` is the
host receive time.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import can
import numpy as np

from drivers.base import DeviceDriver, Route, config_number
from drivers.batches import FrameBatch, SampleBatch
from drivers.chunks import K_EDDY, K_ENC, K_FXY, K_FZMZ, K_LOAD, K_LVDT

TWO_PI = 2.0 * math.pi
RPM_PER_RAD_S = 60.0 / TWO_PI
NAN = math.nan


# ----- samples -----------------------------------------------------------------------------
@dataclass(slots=True)
class DynamometerSample:
    """Kistler 9272 reading. Fz > 0 is compression on the rock (WOB), Mz > 0 resists rotation.

    Published on DYN_FZMZ; Fx/Fy come from the DYN_FXY frame with the same counter if it
    arrived first, else they are NaN.
    """

    t_s: float
    rx_time_s: float
    counter: int
    fx_N: float
    fy_N: float
    fz_N: float
    mz_Nm: float
    saturated: bool
    status: int


@dataclass(slots=True)
class EncoderSample:
    """Rotary encoder: unwrapped angle since the first frame's count, and angular velocity."""

    t_s: float
    rx_time_s: float
    counter: int
    angle_rad: float
    speed_rad_s: float
    status: int

    @property
    def speed_rpm(self) -> float:
        return self.speed_rad_s * RPM_PER_RAD_S


@dataclass(slots=True)
class EddyProbeSample:
    """BHA lateral displacement from the two eddy-current probes."""

    t_s: float
    rx_time_s: float
    counter: int
    x_m: float
    y_m: float
    x_V: float
    y_V: float
    status: int


@dataclass(slots=True)
class LvdtSample:
    """Spindle axial position (0 at the top of travel, growing downwards)."""

    t_s: float
    rx_time_s: float
    counter: int
    position_m: float
    voltage_V: float
    status: int


@dataclass(slots=True)
class LoadCellSample:
    """Static load cell (seed Fig. 4)."""

    t_s: float
    rx_time_s: float
    counter: int
    force_N: float
    signal_mV: float
    status: int


# ----- drivers -----------------------------------------------------------------------------
class DynamometerDriver(DeviceDriver[DynamometerSample]):
    """Kistler 9272 four-component dynamometer: force = charge / sensitivity.

    Saturated when the frame's saturation bits say so, when a charge reaches the amplifier
    range (``calibration.amplifier_range_pC``) or when the status is SATURATED. Out of range
    when Fz leaves ``limits.wob_N`` or |Fx|, |Fy| exceed ``limits.lateral_force_N``.
    """

    device = "dynamometer"
    default_frames = ("DYN_FXY", "DYN_FZMZ")
    default_heartbeat = "HB_DYNO"

    def _setup(self) -> None:
        c = self.config
        self._fx_pC_per_N = config_number(c, "calibration", "fx_pC_per_N")
        self._fy_pC_per_N = config_number(c, "calibration", "fy_pC_per_N")
        self._fz_pC_per_N = config_number(c, "calibration", "fz_pC_per_N")
        self._mz_pC_per_Nm = config_number(c, "calibration", "mz_pC_per_Nm")
        self._range_pC = float(self.calibration.get("amplifier_range_pC", math.inf))
        wob = self.limits.get("wob_N") or {}
        self._fz_min_N = float(wob.get("min", -math.inf))
        self._fz_max_N = float(wob.get("max", math.inf))
        self._lateral_max_N = float(self.limits.get("lateral_force_N", math.inf))
        fxy, fzmz = self.frames
        suffixes = ("Charge", "Sat", "_Status", "_Counter")
        self._route(fxy, ("FxCharge", "FyCharge") + suffixes[1:], self._decode_fxy,
                    batch_hook=self._batch_fxy)
        self._route(fzmz, ("FzCharge", "MzCharge") + suffixes[1:], self._decode_fzmz,
                    batch_hook=self._batch_fzmz)
        # (counter, fx_N, fy_N, saturated, out_of_range) of the last DYN_FXY
        self._pending_fxy: tuple[int, float, float, bool, bool] | None = None
        # the DYN_FXY frames of the batch being handled: (positions, counter, fx, fy, sat)
        self._batch_fxy_rows: tuple[Any, ...] | None = None

    _wants_positions = True

    def _chunk_rule(self, route: Route) -> tuple[int, tuple[float, ...], Any] | None:
        if route.codec.name == self.frames[0]:
            return (K_FXY, (self._fx_pC_per_N, self._fy_pC_per_N, self._lateral_max_N,
                            self._range_pC), None)
        if route.codec.name == self.frames[1]:
            return (K_FZMZ, (self._fz_pC_per_N, self._mz_pC_per_Nm, self._fz_min_N,
                             self._fz_max_N, self._range_pC), DynamometerSample)
        return super()._chunk_rule(route)

    def _chunk_take(self, route: Route, state: Any) -> None:
        if route.codec.name == self.frames[1]:
            pending = self._pending_fxy
            state[:6] = (0.0,) * 6 if pending is None else (1.0, *pending)

    def _chunk_release(self, route: Route, state: list[float]) -> None:
        if route.codec.name == self.frames[1]:
            self._pending_fxy = None if not state[0] else (
                int(state[1]), state[2], state[3], bool(state[4]), bool(state[5]))

    def _end_batch(self) -> None:
        self._settle_fxy()

    def _settle_fxy(self) -> None:
        """A batch's DYN_FXY frames after its last DYN_FZMZ stay pending (as per frame)."""
        rows = self._batch_fxy_rows
        if rows is not None:
            positions, counter, fx, fy, sat = rows
            self._pending_fxy = (int(counter[-1]), float(fx[-1]), float(fy[-1]),
                                 bool(sat[-1]), False)
            self._batch_fxy_rows = None

    def _batch_fxy(self, route: Route, values: tuple[Any, ...], frames: FrameBatch) -> None:
        timed = self._timed_batch(route, values, frames, 4)
        if timed is None:
            return
        fx_pC, fy_pC, sat, status, counter, oor, positions = timed[2]
        fx = fx_pC / self._fx_pC_per_N
        fy = fy_pC / self._fy_pC_per_N
        lim = self._lateral_max_N
        oor = oor | (np.abs(fx) > lim) | (np.abs(fy) > lim)
        saturated = (sat != 0) | (np.abs(fx_pC) >= self._range_pC) \
            | (np.abs(fy_pC) >= self._range_pC)
        if oor.any() or saturated.any() or status.any():
            self._flag_many(oor, saturated, status)
        self._settle_fxy()
        self._batch_fxy_rows = (positions, counter, fx, fy, saturated | (status == 3))

    def _batch_fzmz(self, route: Route, values: tuple[Any, ...], frames: FrameBatch) -> None:
        timed = self._timed_batch(route, values, frames, 4)
        if timed is None:
            return
        t_s, rx, (fz_pC, mz_pC, sat, status, counter, oor, positions) = timed
        fz = fz_pC / self._fz_pC_per_N
        mz = mz_pC / self._mz_pC_per_Nm
        oor = oor | (fz < self._fz_min_N) | (fz > self._fz_max_N)
        saturated = (sat != 0) | (np.abs(fz_pC) >= self._range_pC) \
            | (np.abs(mz_pC) >= self._range_pC)
        if oor.any() or saturated.any() or status.any():
            self._flag_many(oor, saturated, status)
        fx, fy, pending_sat = self._pair_fxy(positions, counter)
        self._publish_batch(SampleBatch(DynamometerSample, {
            "t_s": t_s, "rx_time_s": rx, "counter": counter, "fx_N": fx, "fy_N": fy,
            "fz_N": fz, "mz_Nm": mz, "saturated": saturated | pending_sat | (status == 3),
            "status": status,
        }))

    def _pair_fxy(self, positions: Any, counter: Any) -> tuple[Any, Any, Any]:
        """Fx, Fy and saturation of the DYN_FXY each DYN_FZMZ pairs with (as per frame: the
        last DYN_FXY since the previous DYN_FZMZ, with the same counter; else NaN)."""
        n = counter.shape[0]
        fx = np.full(n, NAN)
        fy = np.full(n, NAN)
        sat = np.zeros(n, dtype=bool)
        pending = self._pending_fxy
        if pending is not None and pending[0] == int(counter[0]):
            rows = self._batch_fxy_rows
            if rows is None or int(rows[0][0]) > int(positions[0]):
                fx[0], fy[0], sat[0] = pending[1], pending[2], pending[3]
        self._pending_fxy = None
        rows = self._batch_fxy_rows
        if rows is None:
            return fx, fy, sat
        fxy_pos, fxy_counter, fxy_fx, fxy_fy, fxy_sat = rows
        last = np.searchsorted(fxy_pos, positions) - 1  # the last DYN_FXY before each
        previous = np.concatenate(([-1], positions[:-1]))  # the DYN_FZMZ before each
        safe = np.maximum(last, 0)
        paired = (last >= 0) & (fxy_pos[safe] > previous) & (fxy_counter[safe] == counter)
        fx[paired] = fxy_fx[safe[paired]]
        fy[paired] = fxy_fy[safe[paired]]
        sat[paired] = fxy_sat[safe[paired]]
        tail = fxy_pos > positions[-1]  # DYN_FXY after the last DYN_FZMZ: pending
        if tail.any():
            self._batch_fxy_rows = tuple(v[tail] for v in rows)
        else:
            self._batch_fxy_rows = None
        return fx, fy, sat

    def _decode_fxy(self, route: Route, values: tuple[Any, ...], msg: can.Message) -> None:
        fx_pC, fy_pC, sat, status, counter, oor = values
        if self._time(route, counter, msg) is None:
            return
        fx = fx_pC / self._fx_pC_per_N
        fy = fy_pC / self._fy_pC_per_N
        lim = self._lateral_max_N
        oor = oor or abs(fx) > lim or abs(fy) > lim
        saturated = bool(sat) or abs(fx_pC) >= self._range_pC or abs(fy_pC) >= self._range_pC
        if oor or saturated or status:
            self._flag(oor, saturated, status)
        self._pending_fxy = (counter, fx, fy, saturated or status == 3, oor)

    def _decode_fzmz(self, route: Route, values: tuple[Any, ...], msg: can.Message) -> None:
        fz_pC, mz_pC, sat, status, counter, oor = values
        t_s = self._time(route, counter, msg)
        if t_s is None:
            return
        fz = fz_pC / self._fz_pC_per_N
        mz = mz_pC / self._mz_pC_per_Nm
        oor = oor or fz < self._fz_min_N or fz > self._fz_max_N
        saturated = bool(sat) or abs(fz_pC) >= self._range_pC or abs(mz_pC) >= self._range_pC
        if oor or saturated or status:
            self._flag(oor, saturated, status)
        pending = self._pending_fxy
        if pending is not None and pending[0] == counter:
            fx, fy = pending[1], pending[2]
            saturated = saturated or pending[3]
        else:
            fx = fy = NAN
        self._pending_fxy = None
        self._publish(DynamometerSample(t_s, msg.timestamp, counter, fx, fy, fz, mz,
                                        saturated or status == 3, status))


class EncoderDriver(DeviceDriver[EncoderSample]):
    """A rotary encoder: angle = unwrapped count * 2 pi / counts_per_rev."""

    device = "encoder"

    def _setup(self) -> None:
        self._counts_per_rev = config_number(self.config, "calibration", "counts_per_rev")
        self._rad_per_count = TWO_PI / self._counts_per_rev
        (frame,) = self.frames
        self._route(frame, ("_Count", "_Speed", "_Status", "_Counter"), self._decode_encoder,
                    batch_hook=self._batch_encoder)
        self._last_count: int | None = None
        self._total_counts = 0

    def _chunk_rule(self, route: Route) -> tuple[int, tuple[float, ...], Any] | None:
        if route.kind == "data":
            return (K_ENC, (self._rad_per_count,), EncoderSample)
        return super()._chunk_rule(route)

    def _chunk_take(self, route: Route, state: Any) -> None:
        if route.kind == "data":
            last = self._last_count
            state[:2] = (NAN if last is None else last, self._total_counts)

    def _chunk_release(self, route: Route, state: list[float]) -> None:
        if route.kind == "data":
            self._last_count = None if math.isnan(state[0]) else int(state[0])
            self._total_counts = int(state[1])

    def _batch_encoder(self, route: Route, values: tuple[Any, ...], frames: FrameBatch) -> None:
        timed = self._timed_batch(route, values, frames, 3)
        if timed is None:
            return
        t_s, rx, (count, speed, status, counter, oor) = timed
        last = self._last_count
        delta = ((np.diff(count, prepend=count[0] if last is None else last) + 0x8000)
                 & 0xFFFF) - 0x8000
        total = self._total_counts + np.cumsum(delta)
        self._total_counts = int(total[-1])
        self._last_count = int(count[-1])
        if oor.any() or status.any():
            self._flag_many(oor, None, status)
        self._publish_batch(SampleBatch(EncoderSample, {
            "t_s": t_s, "rx_time_s": rx, "counter": counter,
            "angle_rad": total * self._rad_per_count, "speed_rad_s": speed, "status": status,
        }))

    def _decode_encoder(self, route: Route, values: tuple[Any, ...], msg: can.Message) -> None:
        count, speed, status, counter, oor = values
        t_s = self._time(route, counter, msg)
        if t_s is None:
            return
        last = self._last_count
        if last is not None:
            self._total_counts += ((count - last + 0x8000) & 0xFFFF) - 0x8000
        self._last_count = count
        if oor or status:
            self._flag(oor, False, status)
        self._publish(EncoderSample(t_s, msg.timestamp, counter,
                                    self._total_counts * self._rad_per_count, speed, status))


class TopEncoderDriver(EncoderDriver):
    """Encoder on the motor side of the drill-string."""

    device = "top_encoder"
    default_frames = ("ENC_TOP",)
    default_heartbeat = "HB_ENC_TOP"


class BottomEncoderDriver(EncoderDriver):
    """Encoder on the BHA (bit side)."""

    device = "bottom_encoder"
    default_frames = ("ENC_BOT",)
    default_heartbeat = "HB_ENC_BOT"


class EddyProbeDriver(DeviceDriver[EddyProbeSample]):
    """Two eddy-current probes: displacement_m = gain_m_per_V * volts + offset_m per axis."""

    device = "eddy_probes"
    default_frames = ("EDDY_XY",)
    default_heartbeat = "HB_EDDY"

    def _setup(self) -> None:
        c = self.config
        self._xg = config_number(c, "calibration", "x_gain_m_per_V")
        self._xo = config_number(c, "calibration", "x_offset_m")
        self._yg = config_number(c, "calibration", "y_gain_m_per_V")
        self._yo = config_number(c, "calibration", "y_offset_m")
        (frame,) = self.frames
        self._route(frame, ("XVoltage", "YVoltage", "_Status", "_Counter"), self._decode_eddy,
                    batch_hook=self._batch_eddy)

    def _chunk_rule(self, route: Route) -> tuple[int, tuple[float, ...], Any] | None:
        if route.kind == "data":
            return (K_EDDY, (self._xg, self._xo, self._yg, self._yo), EddyProbeSample)
        return super()._chunk_rule(route)

    def _batch_eddy(self, route: Route, values: tuple[Any, ...], frames: FrameBatch) -> None:
        timed = self._timed_batch(route, values, frames, 3)
        if timed is None:
            return
        t_s, rx, (x_V, y_V, status, counter, oor) = timed
        if oor.any() or status.any():
            self._flag_many(oor, None, status)
        self._publish_batch(SampleBatch(EddyProbeSample, {
            "t_s": t_s, "rx_time_s": rx, "counter": counter, "x_m": self._xg * x_V + self._xo,
            "y_m": self._yg * y_V + self._yo, "x_V": x_V, "y_V": y_V, "status": status,
        }))

    def _decode_eddy(self, route: Route, values: tuple[Any, ...], msg: can.Message) -> None:
        x_V, y_V, status, counter, oor = values
        t_s = self._time(route, counter, msg)
        if t_s is None:
            return
        if oor or status:
            self._flag(oor, False, status)
        self._publish(EddyProbeSample(t_s, msg.timestamp, counter, self._xg * x_V + self._xo,
                                      self._yg * y_V + self._yo, x_V, y_V, status))


class LvdtDriver(DeviceDriver[LvdtSample]):
    """Spindle LVDT: position_m = gain_m_per_V * volts + offset_m.

    Out of range when the position leaves ``limits.spindle_travel_m`` by more than 1 % of the
    travel (the transducer's own span).
    """

    device = "lvdt"
    default_frames = ("LVDT",)
    default_heartbeat = "HB_LVDT"

    def _setup(self) -> None:
        self._gain = config_number(self.config, "calibration", "gain_m_per_V")
        self._offset = config_number(self.config, "calibration", "offset_m")
        travel = self.limits.get("spindle_travel_m") or {}
        low = float(travel.get("min", -math.inf))
        high = float(travel.get("max", math.inf))
        tol = 0.01 * (high - low) if math.isfinite(high - low) else 0.0
        self._min_m, self._max_m = low - tol, high + tol
        (frame,) = self.frames
        self._route(frame, ("_Voltage", "_Status", "_Counter"), self._decode_lvdt,
                    batch_hook=self._batch_lvdt)

    def _chunk_rule(self, route: Route) -> tuple[int, tuple[float, ...], Any] | None:
        if route.kind == "data":
            return (K_LVDT, (self._gain, self._offset, self._min_m, self._max_m), LvdtSample)
        return super()._chunk_rule(route)

    def _batch_lvdt(self, route: Route, values: tuple[Any, ...], frames: FrameBatch) -> None:
        timed = self._timed_batch(route, values, frames, 2)
        if timed is None:
            return
        t_s, rx, (volts, status, counter, oor) = timed
        position = self._gain * volts + self._offset
        oor = oor | ~((self._min_m <= position) & (position <= self._max_m))
        if oor.any() or status.any():
            self._flag_many(oor, None, status)
        self._publish_batch(SampleBatch(LvdtSample, {
            "t_s": t_s, "rx_time_s": rx, "counter": counter, "position_m": position,
            "voltage_V": volts, "status": status,
        }))

    def _decode_lvdt(self, route: Route, values: tuple[Any, ...], msg: can.Message) -> None:
        volts, status, counter, oor = values
        t_s = self._time(route, counter, msg)
        if t_s is None:
            return
        position = self._gain * volts + self._offset
        oor = oor or not self._min_m <= position <= self._max_m
        if oor or status:
            self._flag(oor, False, status)
        self._publish(LvdtSample(t_s, msg.timestamp, counter, position, volts, status))


class LoadCellDriver(DeviceDriver[LoadCellSample]):
    """Static load cell: force_N = gain_N_per_mV * millivolts + offset_N."""

    device = "load_cell"
    default_frames = ("LOADCELL",)
    default_heartbeat = "HB_LOADCELL"

    def _setup(self) -> None:
        self._gain = config_number(self.config, "calibration", "gain_N_per_mV")
        self._offset = config_number(self.config, "calibration", "offset_N")
        (frame,) = self.frames
        self._route(frame, ("_Signal", "_Status", "_Counter"), self._decode_load,
                    batch_hook=self._batch_load)

    def _chunk_rule(self, route: Route) -> tuple[int, tuple[float, ...], Any] | None:
        if route.kind == "data":
            return (K_LOAD, (self._gain, self._offset), LoadCellSample)
        return super()._chunk_rule(route)

    def _batch_load(self, route: Route, values: tuple[Any, ...], frames: FrameBatch) -> None:
        timed = self._timed_batch(route, values, frames, 2)
        if timed is None:
            return
        t_s, rx, (mV, status, counter, oor) = timed
        if oor.any() or status.any():
            self._flag_many(oor, None, status)
        self._publish_batch(SampleBatch(LoadCellSample, {
            "t_s": t_s, "rx_time_s": rx, "counter": counter,
            "force_N": self._gain * mV + self._offset, "signal_mV": mV, "status": status,
        }))

    def _decode_load(self, route: Route, values: tuple[Any, ...], msg: can.Message) -> None:
        mV, status, counter, oor = values
        t_s = self._time(route, counter, msg)
        if t_s is None:
            return
        if oor or status:
            self._flag(oor, False, status)
        self._publish(LoadCellSample(t_s, msg.timestamp, counter, self._gain * mV + self._offset,
                                     mV, status))
