"""The records of the TOB experiment: what the rig looks like to it, the replies of its
messages (settle outcome, measurement, WOB check), the run summary, and the sample buffers
the step handlers fill from the driver callbacks."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from rig.run.interlocks import Trip
from rig.run.motor import MotorControl
from rig.run.results import StepResult
from rig.session.clock import Clock


@dataclass
class RigHandle:
    """The rig as the runner sees it."""

    clock: Clock
    motor: MotorControl
    drivers: Mapping[str, Any]  # name -> driver (subscribe, latest, is_stale)
    simulated_rig: Any = None
    accelerated: bool = True


@dataclass
class SettleOutcome:
    settled: bool
    settle_time_s: float
    t_s: float


@dataclass
class StepMeasurement:
    window_start_s: float
    window_end_s: float
    revolutions: float
    tob_mean_Nm: float
    tob_std_Nm: float
    tob_samples: int
    wob_mean_N: float
    wob_std_N: float
    top_speed_mean_rpm: float
    bottom_speed_mean_rpm: float
    bottom_speed_std_rpm: float
    rop_m_per_h: float
    stick_fraction: float


@dataclass
class WobCheck:
    stack_index: int
    n_disks: int
    wob_nominal_N: float
    wob_static_mean_N: float
    wob_static_std_N: float
    deviation_fraction: float  # of the Fz change across the disk change (drift-free)
    absolute_deviation_fraction: float  # of the absolute reading (includes drift)
    drift_offset_N: float  # Fz reading minus nominal before the change (0 for the first)
    ok: bool
    accepted: bool


@dataclass
class RunSummary:
    session: str
    status: str  # "finished" | "tripped" | "aborted" | "interrupted"
    reason: str
    results: list[StepResult]
    wob_checks: list[WobCheck]
    duration_sim_s: float
    wall_s: float
    trips: list[Trip] = field(default_factory=list)
    exit_code: int = 0

    @property
    def steps(self) -> int:
        return len(self.results)

    @property
    def settled(self) -> int:
        return sum(1 for r in self.results if r.settled)

    @property
    def tripped(self) -> int:
        return sum(1 for r in self.results if r.tripped)


class _Series:
    """Sample columns of one signal group, appended from driver callbacks (cheap)."""

    __slots__ = ("a", "b", "t")

    def __init__(self) -> None:
        self.t: list[float] = []
        self.a: list[float] = []
        self.b: list[float] = []

    def clear(self) -> None:
        self.t.clear()
        self.a.clear()
        self.b.clear()

    def _length(self) -> int:
        """Rows complete in every column (a callback may be appending on another thread)."""
        return min(len(self.t), len(self.a), len(self.b))

    def tail(self, since_s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Columns of the samples with ``t >= since_s`` (searched from the end)."""
        t = self.t
        n = self._length()
        i = n
        while i > 0 and t[i - 1] >= since_s:
            i = max(i - 256, 0)
        ta = np.asarray(t[i:n], dtype=float)
        lo = int(np.searchsorted(ta, since_s, side="left"))
        return (
            ta[lo:],
            np.asarray(self.a[i + lo : n], dtype=float),
            np.asarray(self.b[i + lo : n], dtype=float),
        )

    def arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        n = self._length()
        return (
            np.asarray(self.t[:n], dtype=float),
            np.asarray(self.a[:n], dtype=float),
            np.asarray(self.b[:n], dtype=float),
        )
