"""The work of one block of points: simulate, classify, and the linear verdict beside it.

:func:`run_block` is what an executor runs (a process-pool worker or a Dask worker): a
module-level function of picklable arguments, returning plain numpy columns and the compute
time. It writes nothing: the store lives with the client, which may not share a file system
with the workers.
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from rig.sweep.classify import Thresholds, classify, settled
from rig.sweep.grid import Grid

MAX_SAMPLES_PER_POINT = 1_000_000  # every step up to this many steps, else every k-th

# column -> numpy dtype, in store order
COLUMNS: dict[str, str] = {
    "index": "int64",
    "i_v": "int32",
    "j_omega0": "int32",
    "omega0": "float64",
    "v": "float64",
    "regime": "str",
    "regime_code": "int8",
    "stick_fraction": "float64",
    "bounce_fraction": "float64",
    "max_speed_ratio": "float64",
    "amplitude": "float64",
    "growth_rate": "float64",
    "linear_abscissa": "float64",
    "linear_stable": "bool",
}
#: with a second start (``SweepSettings.second_perturb``): its verdict beside the first one's
SECOND_COLUMNS: dict[str, str] = {
    "settled": "bool",
    "second_regime": "str",
    "second_regime_code": "int8",
    "second_settled": "bool",
    "coexisting": "bool",
}


@dataclass(frozen=True)
class SweepSettings:
    """Everything that decides a point's result (compared on ``--resume``)."""

    grid: Grid
    model: Any  # sim.model.params.ModelParams (dimensionless, picklable)
    duration: float
    dt: float
    perturb: float = 0.01
    transient: float = 0.5
    thresholds: Thresholds = field(default_factory=Thresholds)
    #: a second start of every point, phi'(0) = omega0 (1 + second_perturb); None: one start
    second_perturb: float | None = None

    @property
    def columns(self) -> dict[str, str]:
        """The store's columns (column -> numpy dtype, in store order)."""
        return COLUMNS if self.second_perturb is None else {**COLUMNS, **SECOND_COLUMNS}

    @property
    def steps_per_point(self) -> int:
        return max(1, round(self.duration / self.dt))

    def as_dict(self) -> dict[str, Any]:
        model = asdict(self.model)
        model["blade_angles_deg"] = [math.degrees(a) for a in model.pop("blade_angles_rad")]
        out = {
            "grid": self.grid.as_dict(),
            "model": model,
            "duration": self.duration,
            "dt": self.dt,
            "perturb": self.perturb,
            "transient": self.transient,
            "thresholds": self.thresholds.as_dict(),
        }
        if self.second_perturb is not None:  # absent otherwise: older stores still resume
            out["second_perturb"] = self.second_perturb
        return out


@dataclass
class BlockResult:
    """Columns of the points of one block (in the order given) and the time they took."""

    columns: dict[str, np.ndarray]
    compute_s: float

    @property
    def points(self) -> int:
        return int(self.columns["index"].size)


def run_point(settings: SweepSettings, index: int) -> dict[str, Any]:
    """Simulate and classify point ``index``; add the linear spectral abscissa there."""
    from sim.model.simulate import simulate
    from sim.model.stability import spectral_abscissa

    i, j, omega0, v = settings.grid.point(index)
    steps = settings.steps_per_point
    every = max(1, math.ceil(steps / MAX_SAMPLES_PER_POINT))

    def verdict_from(perturb: float) -> Any:
        result = simulate(settings.model, omega0, v, settings.duration, dt=settings.dt,
                          perturb=perturb, sample_dt=every * settings.dt)
        return classify(result, settings.transient, settings.thresholds)

    verdict = verdict_from(settings.perturb)
    abscissa = float(spectral_abscissa(settings.model, omega0, v))
    row = {"index": index, "i_v": i, "j_omega0": j, "omega0": omega0, "v": v,
           **verdict.as_dict(), "linear_abscissa": abscissa, "linear_stable": abscissa < 0.0}
    if settings.second_perturb is not None:
        second = verdict_from(settings.second_perturb)
        both = settled(verdict) and settled(second)
        row.update(settled=settled(verdict), second_regime=second.regime,
                   second_regime_code=second.regime_code, second_settled=settled(second),
                   coexisting=both and second.regime_code != verdict.regime_code)
    return row


def run_block(settings: SweepSettings, indices: list[int]) -> BlockResult:
    """The points ``indices`` of the sweep, one after the other (runs on a worker)."""
    start = time.perf_counter()
    rows = [run_point(settings, int(k)) for k in indices]
    columns = {name: np.array([row[name] for row in rows],
                              dtype=object if kind == "str" else kind)
               for name, kind in settings.columns.items()}
    return BlockResult(columns, time.perf_counter() - start)
