"""The records of the TOB experiment: what the rig looks like to it, the replies of its
messages (settle outcome, measurement, WOB check), the run summary, and the sample buffers
the step handlers fill from the driver callbacks."""

from __future__ import annotations

import collections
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
    """Sample columns of one signal group, appended from driver callbacks (cheap).

    Samples come one by one (:meth:`append`) or as column batches (:meth:`add_batch`): a
    batch is only queued (its numpy columns), and the queued batches are joined into the
    lists when the lists are next read (``t``, ``a``, ``b``, :meth:`tail`, :meth:`arrays`),
    once for many batches; a sample one by one first joins what is queued, so the order is
    always the order of arrival."""

    __slots__ = ("_a", "_b", "_pending", "_t")

    def __init__(self) -> None:
        self._t: list[float] = []
        self._a: list[float] = []
        self._b: list[float] = []
        self._pending: collections.deque[tuple[Any, Any, Any, float]] = collections.deque()

    def append(self, t: float, a: float, b: float) -> None:
        """One sample."""
        if self._pending:
            self._join()
        self._t.append(t)
        self._a.append(a)
        self._b.append(b)

    def add_batch(self, t: Any, a: Any, b: Any, a_scale: float = 1.0) -> None:
        """A batch of samples as float64 columns (``a`` to be multiplied by ``a_scale``),
        queued whole: the columns must not change afterwards (a ``drivers.SampleBatch``'s
        never do)."""
        self._pending.append((t, a, b, a_scale))

    def _join(self) -> None:
        """The queued batches into the lists (``a * a_scale`` in float64: the product a
        sample one by one gets)."""
        pending = self._pending
        taken = [pending.popleft() for _ in range(len(pending))]
        if not taken:
            return
        columns: list[Any] = []
        for c in range(3):
            parts = [item[c] for item in taken]
            columns.append(np.concatenate(parts) if len(parts) > 1 else parts[0])
        t, a, b = columns
        scales = [item[3] for item in taken]
        if any(scale != 1.0 for scale in scales):
            a = a * np.repeat(scales, [len(item[1]) for item in taken])
        self._t.extend(t.tolist())
        self._a.extend(a.tolist())
        self._b.extend(b.tolist())

    @property
    def t(self) -> list[float]:
        if self._pending:
            self._join()
        return self._t

    @property
    def a(self) -> list[float]:
        if self._pending:
            self._join()
        return self._a

    @property
    def b(self) -> list[float]:
        if self._pending:
            self._join()
        return self._b

    def clear(self) -> None:
        self._pending.clear()
        self._t.clear()
        self._a.clear()
        self._b.clear()

    def _length(self) -> int:
        """Rows complete in every column (a callback may be appending on another thread)."""
        if self._pending:
            self._join()
        return min(len(self._t), len(self._a), len(self._b))

    def tail(self, since_s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Columns of the samples with ``t >= since_s`` (searched from the end)."""
        n = self._length()
        t = self._t
        i = n
        while i > 0 and t[i - 1] >= since_s:
            i = max(i - 256, 0)
        ta = np.asarray(t[i:n], dtype=float)
        lo = int(np.searchsorted(ta, since_s, side="left"))
        return (
            ta[lo:],
            np.asarray(self._a[i + lo : n], dtype=float),
            np.asarray(self._b[i + lo : n], dtype=float),
        )

    def arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        n = self._length()
        return (
            np.asarray(self._t[:n], dtype=float),
            np.asarray(self._a[:n], dtype=float),
            np.asarray(self._b[:n], dtype=float),
        )
