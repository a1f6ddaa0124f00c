"""One code path over a ``concurrent.futures``-style executor: local pool or Dask.

:func:`open_pool` gives an :class:`ExecutorPool` (an ``Executor`` and how many tasks it runs at
once) for one of

* ``workers=K`` (default: one per core): a local ``ProcessPoolExecutor`` (forkserver start on
  POSIX: no fork of a process whose progress bar or Dask client runs threads);
* ``scheduler="local:N"``: a Dask ``LocalCluster`` of N single-threaded worker processes;
* ``scheduler="tcp://HOST:PORT"`` (any Dask address): the workers of a running Dask scheduler
  (started by the user: ``dask scheduler``, ``dask worker tcp://HOST:PORT``).

Dask is used through ``Client.get_executor()``, so everything after :func:`open_pool` is the
same code for all three (``run_sweep`` here, ``stability_chart`` in ``sim.model.stability``):
submit blocks, collect them with ``concurrent.futures.as_completed``.

Blocks are sized (:func:`block_size`) for about ``TASKS_PER_WORKER`` tasks per worker (load
balance near the end) but at most ``MAX_BLOCK_S`` of estimated compute (what a kill can lose,
and the step of the progress bar). Scheduling a Dask task costs of the order of a millisecond,
so blocks of a second or more keep the overhead below 1 %.
"""

from __future__ import annotations

import math
import os
import sys
import time
from collections.abc import Callable, Iterator
from concurrent.futures import Executor, Future, ProcessPoolExecutor, as_completed
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import Any

from rig.sweep.errors import BlockError, SchedulerError, SweepUsageError
from rig.sweep.store import SweepStore
from rig.sweep.task import BlockResult, SweepSettings, run_block

STEP_COST_S = 1.0e-6  # per kernel step: 0.5 us measured on a free core, about 1 us under load
MAX_BLOCK_S = 60.0
TASKS_PER_WORKER = 4
CONNECT_TIMEOUT_S = 10.0
WORKER_WAIT_S = 60.0
SCHEDULER_HELP = "tcp://HOST:PORT (a Dask scheduler) or local:N (a Dask LocalCluster, N >= 1)"


@dataclass
class ExecutorPool:
    """An executor and its parallelism (``workers``: tasks it runs at once)."""

    executor: Executor
    workers: int
    kind: str  # "process pool", "dask local:N", "dask tcp://HOST:PORT"


def default_workers() -> int:
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not on Linux
        return max(1, os.cpu_count() or 1)


def parse_workers(text: str | None) -> int | None:
    if text is None:
        return None
    try:
        value = int(text)
    except ValueError:
        raise SweepUsageError("--workers", "an integer >= 1", text) from None
    if value < 1:
        raise SweepUsageError("--workers", "an integer >= 1", text)
    return value


def parse_scheduler(text: str) -> tuple[str, Any]:
    """``local:N`` -> ("local", N); ``scheme://...`` -> ("address", text)."""
    if text.startswith("local:"):
        try:
            n = int(text.split(":", 1)[1])
        except ValueError:
            raise SweepUsageError("--scheduler", SCHEDULER_HELP, text) from None
        if n < 1:
            raise SweepUsageError("--scheduler", SCHEDULER_HELP, text)
        return "local", n
    scheme, sep, rest = text.partition("://")
    if not sep or not scheme or not rest:
        raise SweepUsageError("--scheduler", SCHEDULER_HELP, text)
    return "address", text


def _distributed() -> Any:
    try:
        import distributed
    except ModuleNotFoundError as err:
        raise SchedulerError("--scheduler needs dask.distributed: "
                             "pip install 'aberdeen-rig[sweep]'") from err
    return distributed


@contextmanager
def open_pool(workers: int | None = None, scheduler: str | None = None) -> Iterator[ExecutorPool]:
    """The executor for ``--workers`` / ``--scheduler`` (not both), shut down on exit."""
    if workers is not None and scheduler is not None:
        raise SweepUsageError("--scheduler", "either --workers or --scheduler, not both",
                              scheduler)
    if scheduler is None:
        yield from _process_pool(workers or default_workers())
        return
    kind, value = parse_scheduler(scheduler)
    if kind == "local":
        yield from _dask_local(int(value))
    else:
        yield from _dask_remote(str(value))


def _process_pool(workers: int) -> Iterator[ExecutorPool]:
    import multiprocessing

    context = multiprocessing.get_context("forkserver" if sys.platform != "win32" else "spawn")
    pool = ProcessPoolExecutor(max_workers=workers, mp_context=context)
    try:
        yield ExecutorPool(pool, workers, "process pool")
    finally:
        pool.shutdown(wait=True, cancel_futures=True)


def _dask_local(n: int) -> Iterator[ExecutorPool]:
    import logging

    distributed = _distributed()
    cluster = distributed.LocalCluster(n_workers=n, threads_per_worker=1, processes=True,
                                       dashboard_address=None, silence_logs=logging.ERROR)
    try:
        client = distributed.Client(cluster)
        try:
            yield ExecutorPool(client.get_executor(pure=False), n, f"dask local:{n}")
        finally:
            client.close()
    finally:
        cluster.close()


def _dask_remote(address: str) -> Iterator[ExecutorPool]:
    distributed = _distributed()
    try:
        client = distributed.Client(address, timeout=CONNECT_TIMEOUT_S)
    except (OSError, TimeoutError, ValueError) as err:
        first = str(err).splitlines()[0] if str(err) else type(err).__name__
        raise SchedulerError(f"--scheduler: cannot reach the Dask scheduler at {address} "
                             f"({first})") from err
    try:
        try:
            client.wait_for_workers(1, timeout=WORKER_WAIT_S)
        except TimeoutError as err:
            raise SchedulerError(f"--scheduler: no Dask worker joined {address} in "
                                 f"{WORKER_WAIT_S:g} s (start one: dask worker {address})") from err
        slots = max(1, sum(client.nthreads().values()))
        yield ExecutorPool(client.get_executor(pure=False), slots, f"dask {address}")
    finally:
        client.close()


# --------------------------------------------------------------------------- the sweep
def block_size(pending: int, workers: int, steps_per_point: int,
               requested: int | None = None) -> int:
    """Points per task (see the module docstring)."""
    if requested is not None:
        return max(1, requested)
    by_balance = math.ceil(pending / (TASKS_PER_WORKER * max(1, workers)))
    cap = max(1, int(MAX_BLOCK_S / (max(1, steps_per_point) * STEP_COST_S)))
    return max(1, min(by_balance, cap))


@dataclass
class SweepSummary:
    """What ``rig sweep --json`` prints."""

    points: int
    skipped: int
    computed: int
    blocks: int
    block_points: int
    workers: int
    executor: str
    wall_s: float
    compute_s: float
    regimes: dict[str, int] = field(default_factory=dict)
    #: with a second start: points whose two settled runs differ, and points not settled
    coexisting: int | None = None
    unsettled: int | None = None

    @property
    def points_per_s(self) -> float:
        return self.computed / self.wall_s if self.wall_s > 0 else 0.0

    def as_dict(self) -> dict[str, Any]:
        busy = self.compute_s / (self.wall_s * self.workers) if self.wall_s > 0 else 0.0
        return {
            "points": self.points, "skipped": self.skipped, "computed": self.computed,
            "blocks": self.blocks, "block_points": self.block_points,
            "workers": self.workers, "executor": self.executor,
            "wall_s": round(self.wall_s, 4), "compute_s": round(self.compute_s, 4),
            "points_per_s": round(self.points_per_s, 3),
            "compute_s_per_point": round(self.compute_s / self.computed, 6)
            if self.computed else None,
            "utilisation": round(busy, 4), "regimes": dict(self.regimes),
            **({} if self.coexisting is None else
               {"coexisting": self.coexisting, "unsettled": self.unsettled}),
        }


def run_sweep(
    settings: SweepSettings,
    store: SweepStore,
    pool: ExecutorPool,
    block_points: int | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> SweepSummary:
    """Compute every point the store lacks, in blocks on ``pool``; one part per block.

    ``progress(points_done, points_total)`` is called in this thread as blocks are stored.
    On a failed block the others are cancelled and :class:`BlockError` raised; the parts
    written so far stay (``--resume`` goes on from there).
    """
    import numpy as np

    start = time.perf_counter()
    total = settings.grid.size
    done = store.done()
    pending = np.setdiff1d(np.arange(total, dtype=np.int64), done)
    size = block_size(pending.size, pool.workers, settings.steps_per_point, block_points)
    blocks = [pending[i:i + size].tolist() for i in range(0, pending.size, size)]
    finished = int(done.size)
    if progress is not None:
        progress(finished, total)
    compute_s = 0.0
    futures: dict[Future[BlockResult], list[int]] = {
        pool.executor.submit(run_block, settings, block): block for block in blocks
    }
    try:
        for fut in as_completed(futures):
            block = futures[fut]
            try:
                result = fut.result()
            except Exception as err:
                _, _, w, v = settings.grid.point(block[0])
                raise BlockError(f"the block of {len(block)} points from point {block[0]} "
                                 f"(omega0 {w:g}, v {v:g}) failed: {type(err).__name__}: "
                                 f"{err}") from err
            store.write_block(result.columns)
            compute_s += result.compute_s
            finished += result.points
            if progress is not None:
                progress(finished, total)
    finally:
        for fut in futures:
            fut.cancel()
    table = store.read() if finished else None
    regimes: dict[str, int] = {}
    if table is not None:
        names, counts = np.unique(np.asarray(table.column("regime").to_pylist(), dtype=str),
                                  return_counts=True)
        regimes = {str(n): int(c) for n, c in zip(names, counts)}
    coexisting = unsettled = None
    if table is not None and "coexisting" in table.column_names:
        coexisting = int(np.count_nonzero(table.column("coexisting").to_numpy(
            zero_copy_only=False)))
        unsettled = int(np.count_nonzero(~table.column("settled").to_numpy(
            zero_copy_only=False)))
    return SweepSummary(
        points=total, skipped=int(done.size), computed=int(pending.size), blocks=len(blocks),
        block_points=size, workers=pool.workers, executor=pool.kind,
        wall_s=time.perf_counter() - start, compute_s=compute_s, regimes=regimes,
        coexisting=coexisting, unsettled=unsettled,
    )
