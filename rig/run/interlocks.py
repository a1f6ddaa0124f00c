"""Interlock checks (the conditions of the suspenders in ``rig.run.suspenders``).

Each interlock looks at plain values (SI, device sample time ``t_s``) and returns a ``Trip``
when its condition holds; the thresholds are the rig limits (``RigLimits``), nowhere else.
The suspenders wrap these checks and give each trip its configured action; the run engine
quick-stops at once (from inside the sample callback, so the stop is sent within one clock
chunk of the offending sample) and then applies the trip policy. Default actions:

- ``limit`` (torque or force over its limit): quick stop, the step is marked tripped, then
  (after the hold-off) the next step, or abort per the protocol's ``interlocks.on_trip``;
- ``spindle`` (spindle near either end of its travel): stop, the operator resets, the step is
  marked tripped;
- ``stale`` (a device stopped talking): stop and pause until it is back, abort after a timeout;
- ``motor_fault`` (the drive reports a fault): abort safely.

Stick-slip is not an interlock: it is flagged in the step results (``rig.plans.steady``).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from dataclasses import asdict, dataclass
from typing import Any

from rig.config.plan import RigLimits


@dataclass(frozen=True)
class Trip:
    """One interlock firing."""

    kind: str  # "limit" | "spindle" | "stale" | "motor_fault"
    signal: str  # e.g. "tob_Nm", "wob_N", "spindle_position_m", "dynamometer"
    t_s: float  # sample time of the offending sample (or the check time for stale devices)
    value: float
    limit: float
    action: str  # "step" (stop, mark the step, continue or abort per config) | "pause" | "abort"
    message: str

    def to_event(self) -> dict[str, Any]:
        d = asdict(self)
        for k in ("value", "limit"):
            if not math.isfinite(d[k]):
                d[k] = None
        return d


class ForceTorqueLimits:
    """Dynamometer torque and forces and motor torque against the rig limits."""

    def __init__(self, limits: RigLimits) -> None:
        self.tob_limit_Nm = limits.tob_Nm
        self.wob_max_N = limits.wob_max_N
        self.wob_min_N = limits.wob_min_N
        self.lateral_N = limits.lateral_force_N
        self.motor_torque_Nm = limits.motor_torque_Nm

    def check_dynamometer(
        self, t_s: float, fz_N: float, mz_Nm: float, fx_N: float = 0.0, fy_N: float = 0.0
    ) -> Trip | None:
        """The fast path: called for every dynamometer sample (keep it cheap). NaN (a channel
        not received) never trips."""
        lat = self.lateral_N
        if not (
            mz_Nm > self.tob_limit_Nm or mz_Nm < -self.tob_limit_Nm
            or fz_N > self.wob_max_N or fz_N < self.wob_min_N
            or abs(fx_N) > lat or abs(fy_N) > lat
        ):
            return None
        if abs(mz_Nm) > self.tob_limit_Nm:
            return self._trip("tob_Nm", t_s, mz_Nm, self.tob_limit_Nm, "TOB")
        if fz_N > self.wob_max_N:
            return self._trip("wob_N", t_s, fz_N, self.wob_max_N, "WOB")
        if fz_N < self.wob_min_N:
            return self._trip("wob_N", t_s, fz_N, self.wob_min_N, "WOB (tension)")
        name, value = ("fx_N", fx_N) if abs(fx_N) > lat else ("fy_N", fy_N)
        return self._trip(name, t_s, value, lat, "lateral force")

    def check_motor_torque(self, t_s: float, torque_Nm: float) -> Trip | None:
        if abs(torque_Nm) <= self.motor_torque_Nm:
            return None
        return self._trip("motor_torque_Nm", t_s, torque_Nm, self.motor_torque_Nm, "motor torque")

    @staticmethod
    def _trip(signal: str, t_s: float, value: float, limit: float, what: str) -> Trip:
        return Trip(
            kind="limit",
            signal=signal,
            t_s=t_s,
            value=value,
            limit=limit,
            action="step",
            message=f"{what} {value:.4g} over its limit {limit:.4g}",
        )


class SpindleTravel:
    """The spindle (LVDT) must stay ``margin`` away from both ends of its travel."""

    def __init__(self, limits: RigLimits) -> None:
        self.low_m = limits.spindle_min_m + limits.spindle_margin_m
        self.high_m = limits.spindle_max_m - limits.spindle_margin_m

    def check(self, t_s: float, position_m: float) -> Trip | None:
        if self.low_m <= position_m <= self.high_m:
            return None
        limit = self.high_m if position_m > self.high_m else self.low_m
        return Trip(
            kind="spindle",
            signal="spindle_position_m",
            t_s=t_s,
            value=position_m,
            limit=limit,
            action="step",
            message=f"spindle at {position_m * 1000:.1f} mm, near the end of its travel "
            f"({limit * 1000:.1f} mm)",
        )


class StaleDevices:
    """Devices the run needs must keep talking; a stale one pauses the run."""

    def __init__(self, devices: Iterable[str], timeout_s: float) -> None:
        self.devices = tuple(devices)
        self.timeout_s = timeout_s

    def stale(self, health: Mapping[str, bool]) -> list[str]:
        """Names of the watched devices whose health says stale."""
        return [d for d in self.devices if health.get(d, False)]

    def trip(self, t_s: float, names: list[str]) -> Trip:
        return Trip(
            kind="stale",
            signal=",".join(names),
            t_s=t_s,
            value=math.nan,
            limit=self.timeout_s,
            action="pause",
            message=f"device(s) stale: {', '.join(names)}; paused (abort after "
            f"{self.timeout_s:g} s)",
        )


class MotorFault:
    """A fault reported by the drive aborts the run (after stopping, as ever)."""

    def check(self, t_s: float, fault_code: int) -> Trip | None:
        if not fault_code:
            return None
        return Trip(
            kind="motor_fault",
            signal="motor_fault_code",
            t_s=t_s,
            value=float(fault_code),
            limit=0.0,
            action="abort",
            message=f"motor drive fault code {fault_code}",
        )
