"""The records of the TOB experiment: what the rig looks like to it, the replies of its
messages (settle outcome, measurement, WOB check), the run summary, and the sample buffers
the step handlers fill from the driver callbacks."""

from __future__ import annotations

import collections
import threading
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


#: a run of queued batches in :class:`_Series`: rows, scale, matrix height, the matrices
_Run = tuple[tuple[int, int, int], float, int, list[Any]]


class _Series:
    """Sample columns of one signal group (time, ``a``, ``b``), appended from driver callbacks.

    Samples come one by one (:meth:`append`) or as batches: a batch is only queued (as a
    matrix with the rows of time, ``a`` and ``b``: :meth:`add_rows`, :meth:`add_batch`), and
    the queued batches are joined into the float64 buffer when the series is next read
    (``len``, :meth:`last`, :meth:`tail`, :meth:`arrays`), with one ``np.concatenate`` for
    each run of batches of the same rows; a sample one by one first joins what is queued, so
    the order is always the order of arrival.

    Rows once written are never written again (the buffer grows into a new one, and
    :meth:`clear` starts a new one), so the columns read are read-only views that stay what
    they were. Callbacks may run on another thread (a real bus's notifier): writing and
    joining hold a lock, and a read takes the row count before the buffer."""

    __slots__ = ("_buf", "_lock", "_n", "_pending", "_tail")

    _START = 4096
    _COLUMNS = (0, 1, 2)  # the rows of a batch given as columns (add_batch)

    def __init__(self) -> None:
        self._buf = np.empty((3, self._START))
        self._n = 0
        #: the queued batches in runs of the same rows, scale and matrix height:
        #: ``(rows, a_scale, height, [matrix, ...])``, the newest run last (``_tail``)
        self._pending: collections.deque[_Run] = collections.deque()
        self._tail: _Run | None = None
        self._lock = threading.Lock()

    def append(self, t: float, a: float, b: float) -> None:
        """One sample."""
        with self._lock:
            if self._pending:
                self._join_locked()
            n = self._n
            if n == self._buf.shape[1]:
                self._grow(n + 1)
            buf = self._buf
            buf[0, n] = t
            buf[1, n] = a
            buf[2, n] = b
            self._n = n + 1

    def add_rows(self, matrix: Any, rows: tuple[int, int, int], a_scale: float = 1.0) -> None:
        """A batch of samples as a float64 matrix with a column per sample: ``rows`` are its
        rows of time, ``a`` (to be multiplied by ``a_scale``) and ``b``. Queued whole: the
        matrix must not change afterwards (a ``drivers.SampleBatch``'s never does); batches
        of the same ``rows`` object, scale and matrix height in a row are joined with one
        concatenate (the run is extended here: joining does no work per batch)."""
        height = matrix.shape[0]
        with self._lock:
            run = self._tail
            if run is not None and run[0] is rows and run[1] == a_scale and run[2] == height:
                run[3].append(matrix)
            else:
                run = self._tail = (rows, a_scale, height, [matrix])
                self._pending.append(run)

    def add_batch(self, t: Any, a: Any, b: Any, a_scale: float = 1.0) -> None:
        """A batch of samples as columns (``a`` to be multiplied by ``a_scale``)."""
        self.add_rows(np.vstack((t, a, b)).astype(float, copy=False), self._COLUMNS, a_scale)

    def _grow(self, need: int) -> None:
        cap = max(need, 2 * self._buf.shape[1])
        buf = np.empty((3, cap))
        buf[:, : self._n] = self._buf[:, : self._n]
        self._buf = buf

    def _join(self) -> None:
        with self._lock:
            self._join_locked()

    def _join_locked(self) -> None:
        """The queued batches into the buffer (``a * a_scale`` in float64: the product a
        sample one by one gets)."""
        pending = self._pending
        if not pending:
            return
        runs = [(rows, scale, matrices[0] if len(matrices) == 1
                 else np.concatenate(matrices, axis=1))
                for rows, scale, _, matrices in pending]
        pending.clear()
        self._tail = None
        n = self._n
        end = n + sum([joined.shape[1] for _, _, joined in runs])
        if end > self._buf.shape[1]:
            self._grow(end)
        buf = self._buf
        for rows, scale, joined in runs:
            k = n + joined.shape[1]
            t_row, a_row, b_row = rows
            buf[0, n:k] = joined[t_row]
            if scale != 1.0:
                np.multiply(joined[a_row], scale, out=buf[1, n:k])
            else:
                buf[1, n:k] = joined[a_row]
            buf[2, n:k] = joined[b_row]
            n = k
        self._n = end

    def clear(self) -> None:
        with self._lock:
            self._pending.clear()
            self._tail = None
            self._buf = np.empty((3, self._START))
            self._n = 0

    def __len__(self) -> int:
        if self._pending:
            self._join()
        return self._n

    def _rows(self) -> np.ndarray:
        """The rows written so far, read-only (the count is taken before the buffer)."""
        if self._pending:
            self._join()
        n = self._n
        rows = self._buf[:, :n]
        rows.flags.writeable = False
        return rows

    def last(self) -> tuple[float, float, float] | None:
        """The newest sample (time, a, b), or None before the first."""
        if self._pending:
            self._join()
        n = self._n
        if n == 0:
            return None
        t, a, b = self._buf[:, n - 1].tolist()
        return t, a, b

    def last_t(self) -> float | None:
        """The newest sample's time, or None before the first."""
        last = self.last()
        return None if last is None else last[0]

    def tail(self, since_s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Columns of the samples with ``t >= since_s`` (searched from the end, in steps of
        256 samples, then by bisection within the last step)."""
        rows = self._rows()
        t = rows[0]
        n = t.shape[0]
        i = 0
        if n:
            # the samples before each step back: t[n-1], t[n-257], ...; the first of them
            # earlier than since_s ends the search there
            before = t[n - 1 :: -256] < since_s
            j = int(np.argmax(before))
            if before[j]:
                i = n - 256 * j
        lo = i + int(np.searchsorted(t[i:], since_s, side="left"))
        return rows[0, lo:], rows[1, lo:], rows[2, lo:]

    def arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        rows = self._rows()
        return rows[0], rows[1], rows[2]
