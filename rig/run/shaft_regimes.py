"""Top and bottom speed of the simulated rig with the flexible shaft (its dynamic regimes).

:func:`flexible_shaft_run` drives the simulated rig (``config/sim.yaml`` with
``shaft.kind: flexible``) at one disk stack and one commanded speed through the project's
own session and drivers (accelerated clock, CAN frames decoded by the encoder drivers) and
returns the encoders' speed samples. :func:`stick_slip_stats` says whether the bottom stuck:
stick-slip is the bottom (bit) speed reaching zero periodically while the top turns.
Used by ``tools/flexible_stick_slip.py`` (the figure in docs/) and its test.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass
from typing import Any

import numpy as np

#: below this bottom speed (rpm) the bit counts as stuck (the encoder's speed noise is
#: 0.002 rad/s = 0.02 rpm, config/sim.yaml)
STUCK_RPM = 0.2


@dataclass(frozen=True)
class ShaftRun:
    """Encoder samples after the settling time: time (s), top and bottom speed (rpm)."""

    n_disks: int
    speed_cmd_rpm: float
    wob_N: float
    t_s: np.ndarray
    top_rpm: np.ndarray
    bottom_rpm: np.ndarray


@dataclass(frozen=True)
class StickSlipStats:
    stuck_fraction: float      # of the bottom samples below STUCK_RPM
    stick_episodes: int        # separate stuck intervals
    bottom_min_rpm: float
    bottom_max_rpm: float
    top_min_rpm: float

    @property
    def stick_slip(self) -> bool:
        """The bottom stops repeatedly (at least twice) while the top keeps turning."""
        return self.stick_episodes >= 2 and self.top_min_rpm > STUCK_RPM


def flexible_shaft_run(n_disks: int, speed_rpm: float, duration_s: float,
                       settle_s: float = 8.0, seed: int = 0,
                       plant: dict[str, Any] | None = None) -> ShaftRun:
    """Drive the flexible-shaft rig at ``speed_rpm`` with ``n_disks`` disks; keep the encoder
    samples of the ``duration_s`` after ``settle_s``. The motor ends at zero."""
    from rig.config.sim import load_plant_config, validate_plant_config
    from rig.session.core import Session

    raw = copy.deepcopy(plant if plant is not None else load_plant_config())
    raw["shaft"]["kind"] = "flexible"
    raw = validate_plant_config(raw, raw.get("_file", "sim.yaml"))
    session = Session("sim", plant_config=raw, seed=seed)
    top: list[tuple[float, float]] = []
    bottom: list[tuple[float, float]] = []
    try:
        session.set_disk_stack(n_disks)
        wob = float(session.sim.wob_static_N)
        motor = session.motor
        motor.set_acceleration_rpm_per_s(120.0)
        motor.enable()
        try:
            motor.set_speed_rpm(speed_rpm)
            session.sleep(settle_s)
            drivers = session.drivers
            off_top = drivers.top_encoder.subscribe(
                lambda s: top.append((s.t_s, s.speed_rpm)))
            off_bottom = drivers.bottom_encoder.subscribe(
                lambda s: bottom.append((s.t_s, s.speed_rpm)))
            session.sleep(duration_s)
            off_top()
            off_bottom()
        finally:
            motor.stop_rotation()
            session.sleep(2.0)
            motor.disable()
            session.sleep(0.2)
    finally:
        session.close()
    t_top = np.array(top).reshape(-1, 2)
    t_bot = np.array(bottom).reshape(-1, 2)
    n = min(len(t_top), len(t_bot))
    return ShaftRun(n_disks, float(speed_rpm), wob, t_bot[:n, 0], t_top[:n, 1], t_bot[:n, 1])


def stick_slip_stats(run: ShaftRun) -> StickSlipStats:
    """How often and how long the bottom stuck in ``run`` (module docstring)."""
    stuck = run.bottom_rpm < STUCK_RPM
    starts = int(np.count_nonzero(stuck[1:] & ~stuck[:-1]) + (1 if stuck[:1].any() else 0))
    return StickSlipStats(float(stuck.mean()), starts, float(run.bottom_rpm.min()),
                          float(run.bottom_rpm.max()), float(run.top_rpm.min()))
