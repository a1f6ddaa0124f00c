"""The model driven by a random hook load around its static value (the regenerative study).

The static load on the bit is w0 = ``string_weight`` - hook load (``DrillStringSimulator``);
steady drilling at v has hook load 0, so w0 = ``model.steady_load(v)``. A noise-driven run
keeps that static WOB and adds a random hook load of relative size ``noise``::

    hook_load(t) = noise * w0 * N(0, 1)      (redrawn every ``sample_dt``)

so the load on the bit is w0 (1 + noise N(0, 1)) and its mean stays w0 (the bit stays on
bottom unless the dynamics lift it). Passing ``w0 (1 + noise N)`` as the hook load instead
takes the whole static WOB off the bit, which then lifts off at once.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from sim.model.params import ModelParams
from sim.model.simulate import DrillStringSimulator


@dataclass(frozen=True)
class NoiseRun:
    """Samples of one noise-driven run, every ``sample_dt`` after the discarded start.

    ``load`` is the load applied to the bit (w0 less the hook load), ``depth`` the total
    depth of cut, ``speed`` the bit speed phi', ``stuck`` / ``in_contact`` the bit's mode.
    """

    omega0: float
    v: float
    sample_dt: float
    static_load: float
    load: np.ndarray
    depth: np.ndarray
    speed: np.ndarray
    stuck: np.ndarray
    in_contact: np.ndarray

    @property
    def stick_fraction(self) -> float:
        return float(self.stuck.mean())

    @property
    def off_bottom_fraction(self) -> float:
        return float(1.0 - self.in_contact.mean())


def noise_driven_run(model: ModelParams, omega0: float, v: float, duration: float,
                     discard: float = 0.0, sample_dt: float = 0.025, noise: float = 0.02,
                     seed: int = 0, perturb: float | Sequence[float] = 0.01) -> NoiseRun:
    """Run the model at (omega0, v) for ``duration`` (dimensionless) with a random hook load
    of relative std ``noise`` around the static one (module docstring); keep the samples
    after ``discard``."""
    if not (0.0 <= discard < duration):
        raise ValueError(f"discard: expected 0 <= discard < duration ({duration}), "
                         f"found {discard!r}")
    rng = np.random.default_rng(seed)
    sim = DrillStringSimulator(model, omega0, v, perturb=perturb)
    static = sim.string_weight        # hook load 0: the static WOB of steady drilling
    n = round(duration / sample_dt)
    keep = round(discard / sample_dt)
    hook = noise * static * rng.standard_normal(n)
    load = np.empty(n)
    depth = np.empty(n)
    speed = np.empty(n)
    stuck = np.empty(n, dtype=bool)
    contact = np.empty(n, dtype=bool)
    for k in range(n):
        state = sim.advance(sample_dt, hook_load=float(hook[k]))
        load[k] = static - hook[k]
        speed[k] = state[3]
        d = sim.blade_depths()
        depth[k] = float(d[d > 0].sum())
        contact[k] = bool((d > 0).any())
        stuck[k] = sim.stuck
    return NoiseRun(float(omega0), float(v), float(sample_dt), float(static), load[keep:],
                    depth[keep:], speed[keep:], stuck[keep:], contact[keep:])
