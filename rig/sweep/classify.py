"""The regime of one simulated point, from its time histories after the transient.

Everything is measured over the kept window ``tau >= transient * duration`` of a
:class:`sim.model.simulate.SimulationResult` sampled at every step (or nearly):

* stick fraction and bounce fraction: the fraction of kept samples with the bit stuck
  (phi' = 0 held by the set-valued torque) and off bottom (no blade below the surface);
* max bit speed / omega0: the largest phi'/omega0 (a stick-slip severity: 2-3 is typical);
* amplitude: half the peak-to-peak of phi'/omega0;
* growth rate: the slope of log(amplitude) over five equal segments of the kept window (per
  unit of dimensionless time). For a decaying oscillation it approaches the spectral abscissa
  of the linear chart, which is a check of both.

Regimes (first match): stick-slip with bit-bounce (both fractions above their threshold),
stick-slip, bit-bounce, decays, else torsional limit cycle: a sustained (or still growing,
``growth_rate > 0``) oscillation with the bit always turning and always cutting. Decays: a
growth rate below ``-decay_rate``; or below ``-slow_decay_rate`` with the amplitude of the last
segment under ``small_amplitude`` (a slow decay near the linear boundary, still of the order
of the initial kick); or an amplitude that is numerically zero. A large oscillation that
shrinks slowly stays a limit cycle until a longer run shows it dying out.

Settled (:func:`settled`): the run reached its attractor: it decays, the bit sticks or bounces
(the nonlinearity that bounds the oscillation is engaged: such a run's amplitude fluctuates,
chaotically at low omega0, but its regime stays), or its amplitude no longer changes
(``|growth rate| < SETTLED_GROWTH``). Only settled runs are compared when a point is
simulated from two starts (coexisting attractors, ``rig sweep --second-perturb``): near the
linear boundary an oscillation may still be growing at the end of the run, and a run from a
larger kick already saturated there is the same attractor reached sooner, not another one.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

REGIMES: tuple[str, ...] = (
    "decays",
    "torsional limit cycle",
    "stick-slip",
    "bit-bounce",
    "stick-slip with bit-bounce",
)
DECAYS, LIMIT_CYCLE, STICK_SLIP, BIT_BOUNCE, STICK_SLIP_BOUNCE = range(len(REGIMES))
#: |growth rate| (per unit dimensionless time) below which a sustained oscillation is settled:
#: measured (T = 1000-2000): saturated limit cycles |rate| < 1e-6, ones still growing 3e-4 to
#: 4e-3 (there the rate equals the linear chart's abscissa: the linear growth phase)
SETTLED_GROWTH = 2e-4


@dataclass(frozen=True)
class Thresholds:
    """What counts as stick-slip, bit-bounce and decay (see the module docstring)."""

    stick_fraction: float = 1e-3
    bounce_fraction: float = 1e-3
    decay_rate: float = 1e-3
    slow_decay_rate: float = 1e-4
    small_amplitude: float = 0.02
    zero_amplitude: float = 1e-9
    segments: int = 5

    def as_dict(self) -> dict[str, float]:
        return {k: float(v) for k, v in asdict(self).items()}


@dataclass(frozen=True)
class Verdict:
    """Regime and severity of one point (the columns of the store besides the grid)."""

    regime: str
    regime_code: int
    stick_fraction: float
    bounce_fraction: float
    max_speed_ratio: float
    amplitude: float
    growth_rate: float

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


def regime_code(name: str) -> int:
    return REGIMES.index(name)


def _growth_rate(tau: np.ndarray, ratio: np.ndarray, segments: int) -> tuple[float, float]:
    """(growth rate of the half peak-to-peak over ``segments`` pieces, last piece's amplitude)."""
    pieces = np.array_split(np.arange(ratio.size), segments)
    centres, amps = [], []
    for idx in pieces:
        if idx.size < 2:
            continue
        seg = ratio[idx]
        centres.append(float(tau[idx].mean()))
        amps.append(0.5 * float(seg.max() - seg.min()))
    if len(amps) < 2:
        return 0.0, amps[-1] if amps else 0.0
    a = np.asarray(amps)
    if np.any(a <= 0.0):
        return (-math.inf if a[-1] <= 0.0 else 0.0), float(a[-1])
    slope = float(np.polyfit(np.asarray(centres), np.log(a), 1)[0])
    return slope, float(a[-1])


def classify(result: Any, transient: float = 0.5,
             thresholds: Thresholds | None = None) -> Verdict:
    """The :class:`Verdict` of a ``SimulationResult`` (uses tau, phid, stick, bounce, omega0)."""
    th = thresholds or Thresholds()
    if not 0.0 <= transient < 1.0:
        raise ValueError(f"transient: expected a fraction in [0, 1), found {transient!r}")
    tau = np.asarray(result.tau)
    if tau.size == 0:
        raise ValueError("classify: the result has no samples")
    keep = tau >= transient * float(tau[-1])
    if np.count_nonzero(keep) < 2 * th.segments:
        keep = np.zeros(tau.size, dtype=bool)
        keep[-min(tau.size, 2 * th.segments):] = True
    ratio = np.asarray(result.phid)[keep] / float(result.omega0)
    stick = float(np.mean(np.asarray(result.stick)[keep]))
    bounce = float(np.mean(np.asarray(result.bounce)[keep]))
    amplitude = 0.5 * float(ratio.max() - ratio.min())
    rate, last = _growth_rate(tau[keep], ratio, th.segments)
    sticks, bounces = stick > th.stick_fraction, bounce > th.bounce_fraction
    if sticks and bounces:
        code = STICK_SLIP_BOUNCE
    elif sticks:
        code = STICK_SLIP
    elif bounces:
        code = BIT_BOUNCE
    elif (rate < -th.decay_rate or last <= th.zero_amplitude
          or (rate < -th.slow_decay_rate and last < th.small_amplitude)):
        code = DECAYS
    else:
        code = LIMIT_CYCLE
    return Verdict(
        regime=REGIMES[code], regime_code=code, stick_fraction=stick, bounce_fraction=bounce,
        max_speed_ratio=float(ratio.max()), amplitude=amplitude,
        growth_rate=rate,
    )


def settled(verdict: Verdict) -> bool:
    """Did the run reach its attractor (decays, or a sustained oscillation of steady size)?"""
    return (verdict.regime_code != LIMIT_CYCLE
            or abs(verdict.growth_rate) < SETTLED_GROWTH)
