"""Linear stability of steady drilling: characteristic roots and stability charts.

Linearisation (MODEL.md "Non-dimensional form", "Non-uniform blades"; seed Eqs 10-11)
-------------------------------------------------------------------------------------
About steady drilling at (omega0, v) (x = v0 tau + x~, phi = omega0 tau + phi~), blade i
trails its predecessor by alpha_i and cuts d_i = x(tau) - x(tau - tau_i) with
phi(tau) - phi(tau - tau_i) = alpha_i. The steady delay is tau_i = alpha_i / omega0, and a
perturbation of the angle changes the delay by -(phi~(tau) - phi~(tau - tau_i)) / omega0, so
the depth of cut of blade i changes by

    d~_i = (x~ - x~(tau - tau_i)) - v (phi~ - phi~(tau - tau_i)),       v = v0 / omega0.

The total depth d = sum_i d_i enters the axial equation with -psi and the torsional one with -1
(cutting on, H(phi') = H(d) = 1, no change of the wear-flat terms in the smooth regime), so

    x''   + 2 zeta beta x' + beta^2 x = -psi sum_i [(x - x_i) - v (phi - phi_i)]
    phi'' + 2 kappa phi'   +        phi = -    sum_i [(x - x_i) - v (phi - phi_i)]

with x_i = x(tau - tau_i), phi_i = phi(tau - tau_i). For n equal angles 2 pi / n this is the
seed's Eqs 10-11 (one delay 2 pi / (n omega0)).

As a first-order system, state y = (x, x', phi, phi') (dimension 4) and n discrete delays:

    y'(tau) = A0 y(tau) + sum_i A1 y(tau - tau_i)

    A0 = [[ 0,                1,          0,            0       ],
          [ -(beta^2 + n psi), -2 zeta beta, n psi v,      0       ],
          [ 0,                0,          0,            1       ],
          [ -n,               0,          -(1 - n v),   -2 kappa]]
    A1 = [[0, 0, 0, 0], [psi, 0, -psi v, 0], [0, 0, 0, 0], [1, 0, -v, 0]]

(one A1 for every blade: only the delays differ). Its characteristic function
det(l I - A0 - sum_i A1 exp(-l tau_i)) reduces to the 2 x 2 determinant

    f(l) = (l^2 + 2 zeta beta l + beta^2)(l^2 + 2 kappa l + 1)
           - v S(l) (l^2 + 2 zeta beta l + beta^2) + psi S(l) (l^2 + 2 kappa l + 1),
    S(l) = sum_i (1 - exp(-alpha_i l / omega0)),

and for equal angles S = n E(l), E(l) = 1 - exp(-2 pi l / (n omega0)): the seed's
characteristic equation. Equal angles are merged (:func:`delay_groups`), so n equal angles give
the uniform model bit for bit.

Numerics
--------
Rightmost roots: the infinitesimal generator of the DDE is discretised by Chebyshev
collocation on [-tau_max, 0] (Breda, Maset & Vermiglio 2005; the method of TRACE-DDE and of
DDE-BIFTOOL's ``dde_stst_eig_cheb``). Because the delayed terms only involve the positions
(x, phi), only their history is collocated: the matrix has size 4 + 2 N for N nodes besides
tau = 0 (the velocity histories would only add spurious eigenvalues of the differentiation
matrix). The eigenvalues (dense ``numpy.linalg.eig``) are then polished by Newton's method on
f, and each root carries its relative residual |f(l)| / (|A B| + |v S A| + |psi S B|).

The chart (:func:`stability_chart`) does the same per grid point, vectorised over the points
of a block of rows with few nodes (chosen from the longest delay), polishing the rightmost
eigenvalues and redoing a point with twice the nodes when the rightmost eigenvalue moved under
the polish (the collocation was not converged there). Blocks of rows go to any
``concurrent.futures.Executor``.
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable, Iterable, Sequence
from concurrent.futures import Executor, Future, ProcessPoolExecutor, as_completed
from dataclasses import dataclass, field
from functools import lru_cache
from typing import Any, Protocol

import numpy as np

from sim.errors import ConfigError

__all__ = [
    "CharacteristicRoot",
    "LinearModel",
    "StabilityChart",
    "characteristic_derivative",
    "characteristic_function",
    "chart_nodes",
    "default_nodes",
    "delay_groups",
    "generator_matrix",
    "linear_dde_matrices",
    "relative_residual",
    "rightmost_roots",
    "spectral_abscissa",
    "stability_chart",
]

# Blade angles closer than this (rad) are one delay.
ANGLE_MERGE_TOLERANCE_RAD = 1e-12
# Newton on f: iterations and the relative residual below which a root counts as converged.
NEWTON_ITERATIONS = 40
CONVERGED_RESIDUAL = 1e-10
# Largest frequency |Im l| the node rules are meant to resolve (the rightmost roots of the
# Table 1 model lie below |Im l| ~ 12; the collocation resolves |l| tau_max < ~ N).
FREQUENCY_SCALE = 14.0
MAX_NODES = 160  # chart points (a point still untrusted there keeps its best value)
MAX_ROOT_NODES = 400  # rightmost_roots' default: enough down to omega0 ~ 0.1 (tau_max ~ 16)


class ModelParamsLike(Protocol):
    """What the stability analysis reads from ``sim.model.params.ModelParams``."""

    beta: float
    psi: float
    zeta: float
    kappa: float
    blade_angles_rad: tuple[float, ...]


@dataclass(frozen=True)
class LinearModel:
    """The parameters of the linearised model (picklable, sent to chart workers)."""

    beta: float
    psi: float
    zeta: float
    kappa: float
    blade_angles_rad: tuple[float, ...]

    @classmethod
    def from_params(cls, params: ModelParamsLike | LinearModel) -> LinearModel:
        """Take the fields of a ``ModelParams`` (or anything with them) and check them."""
        if isinstance(params, LinearModel):
            return params
        model = cls(
            beta=float(params.beta),
            psi=float(params.psi),
            zeta=float(params.zeta),
            kappa=float(params.kappa),
            blade_angles_rad=tuple(float(a) for a in params.blade_angles_rad),
        )
        model.check()
        return model

    def check(self) -> None:
        """Raise ``ConfigError`` for values the analysis cannot use."""
        src = "<model parameters>"
        for key in ("beta", "psi", "zeta", "kappa"):
            value = getattr(self, key)
            if not math.isfinite(value) or value < 0 or (key == "beta" and value == 0):
                raise ConfigError(src, key, "a finite number >= 0 (beta > 0)", value)
        angles = self.blade_angles_rad
        if not angles or any(not math.isfinite(a) or a <= 0 for a in angles):
            raise ConfigError(src, "blade_angles_rad", "angles > 0", angles)
        if abs(math.fsum(angles) - 2 * math.pi) > 1e-6:
            raise ConfigError(src, "blade_angles_rad", "angles summing to 2 pi", angles)

    @property
    def n_blades(self) -> int:
        return len(self.blade_angles_rad)

    @property
    def max_angle(self) -> float:
        return max(a for a, _ in delay_groups(self))


def delay_groups(model: LinearModel) -> tuple[tuple[float, int], ...]:
    """Distinct blade angles with their multiplicities, largest angle first.

    Angles within ``ANGLE_MERGE_TOLERANCE_RAD`` of each other are one group; when all angles
    are equal the group is exactly ``(2 pi / n, n)``, so equal angles reproduce the uniform
    model exactly whatever rounding the angles went through.
    """
    return _delay_groups(model.blade_angles_rad)


@lru_cache(maxsize=256)
def _delay_groups(angles: tuple[float, ...]) -> tuple[tuple[float, int], ...]:
    n = len(angles)
    if max(angles) - min(angles) <= ANGLE_MERGE_TOLERANCE_RAD:
        return ((2.0 * math.pi / n, n),)
    groups: list[list[float]] = []
    for a in sorted(angles, reverse=True):
        if groups and abs(groups[-1][0] - a) <= ANGLE_MERGE_TOLERANCE_RAD:
            groups[-1][1] += 1
        else:
            groups.append([a, 1])
    return tuple((float(a), int(m)) for a, m in groups)


@dataclass(frozen=True)
class CharacteristicRoot:
    """One characteristic root l with its relative residual |f(l)| / scale."""

    value: complex
    residual: float
    collocation_value: complex = field(default=0j, compare=False)

    @property
    def re(self) -> float:
        return float(self.value.real)

    @property
    def im(self) -> float:
        return float(self.value.imag)

    def as_dict(self) -> dict[str, float]:
        return {"re": self.re, "im": self.im, "residual": float(self.residual)}


# --------------------------------------------------------------------- characteristic function
def _parts(
    model: LinearModel, omega0: Any, v: Any, lam: Any
) -> tuple[Any, Any, Any, Any, Any, Any, Any, Any]:
    """A, A', B, B', S, S' of the characteristic function (broadcasting numpy arrays)."""
    lam = np.asarray(lam, dtype=complex)
    omega0 = np.asarray(omega0, dtype=float)
    zb = model.zeta * model.beta
    a = lam * lam + 2.0 * zb * lam + model.beta**2
    da = 2.0 * lam + 2.0 * zb
    b = lam * lam + 2.0 * model.kappa * lam + 1.0
    db = 2.0 * lam + 2.0 * model.kappa
    s = np.zeros(np.broadcast(lam, omega0).shape, dtype=complex)
    ds = np.zeros_like(s)
    with np.errstate(over="ignore", invalid="ignore"):
        for angle, count in delay_groups(model):
            delay = angle / omega0
            e = np.exp(-delay * lam)
            s = s + count * (1.0 - e)
            ds = ds + count * delay * e
    return a, da, b, db, s, ds, np.asarray(v, dtype=float), lam


def characteristic_function(model_params: Any, omega0: Any, v: Any, lam: Any) -> Any:
    """f(l) = A B - v S A + psi S B (module docstring); broadcasts over arrays."""
    model = LinearModel.from_params(model_params)
    a, _, b, _, s, _, v, _ = _parts(model, omega0, v, lam)
    return a * b - v * s * a + model.psi * s * b


def characteristic_derivative(model_params: Any, omega0: Any, v: Any, lam: Any) -> Any:
    """df/dl."""
    model = LinearModel.from_params(model_params)
    a, da, b, db, s, ds, v, _ = _parts(model, omega0, v, lam)
    return da * b + a * db - v * (ds * a + s * da) + model.psi * (ds * b + s * db)


def relative_residual(model_params: Any, omega0: Any, v: Any, lam: Any) -> Any:
    """|f(l)| / (|A B| + |v S A| + |psi S B|): the residual reported with each root."""
    model = LinearModel.from_params(model_params)
    a, _, b, _, s, _, v, _ = _parts(model, omega0, v, lam)
    f = a * b - v * s * a + model.psi * s * b
    scale = np.abs(a * b) + np.abs(v * s * a) + np.abs(model.psi * s * b)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.abs(f) / np.where(scale > 0, scale, 1.0)


def _newton(model: LinearModel, omega0: Any, v: Any, lam: Any, iterations: int) -> Any:
    """Vectorised Newton on f from the starting values ``lam`` (broadcast shape out).

    Only the values still moving are iterated; NaN starting values stay NaN.
    """
    lam0, w0, v0 = np.broadcast_arrays(np.asarray(lam, dtype=complex),
                                       np.asarray(omega0, dtype=float),
                                       np.asarray(v, dtype=float))
    shape = lam0.shape
    lam_all = lam0.ravel().copy()
    w_all, v_all = w0.ravel(), v0.ravel()
    active = np.nonzero(np.isfinite(lam_all))[0]
    zb2 = 2.0 * model.zeta * model.beta
    k2 = 2.0 * model.kappa
    b2 = model.beta**2
    psi = model.psi
    groups = delay_groups(model)
    with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
        for _ in range(iterations):
            if active.size == 0:
                break
            lam = lam_all[active]
            v = v_all[active]
            inv_w = 1.0 / w_all[active]
            a = lam * (lam + zb2) + b2
            b = lam * (lam + k2) + 1.0
            s = np.zeros_like(lam)
            ds = np.zeros_like(lam)
            for angle, count in groups:
                delay = angle * inv_w
                e = np.exp(-delay * lam)
                s += count * (1.0 - e)
                ds += (count * delay) * e
            bvs = b - v * s
            f = a * bvs + psi * s * b
            df = ((2.0 * lam + zb2) * bvs + a * (2.0 * lam + k2 - v * ds)
                  + psi * (ds * b + s * (2.0 * lam + k2)))
            step = f / df
            finite = np.isfinite(step)
            step = np.where(finite, step, 0.0)
            lam_all[active] = lam - step
            moving = finite & (np.abs(step) > 1e-15 * (1.0 + np.abs(lam)))
            active = active[moving]
    return lam_all.reshape(shape)


# ----------------------------------------------------------------------------- the DDE itself
def linear_dde_matrices(
    model_params: Any, omega0: float, v: float
) -> tuple[np.ndarray, list[tuple[float, np.ndarray]]]:
    """(A0, [(tau_i, A_i), ...]) of y' = A0 y + sum_i A_i y(tau - tau_i), y = (x, x', phi, phi').

    Equal blade angles are merged: A_i is the multiplicity times A1 (module docstring).
    """
    model = LinearModel.from_params(model_params)
    a0 = _a0(model, v)
    a1 = np.zeros((4, 4))
    a1[1, 0], a1[1, 2] = model.psi, -model.psi * v
    a1[3, 0], a1[3, 2] = 1.0, -v
    return a0, [(angle / omega0, count * a1) for angle, count in delay_groups(model)]


def _a0(model: LinearModel, v: float) -> np.ndarray:
    n = model.n_blades
    return np.array([
        [0.0, 1.0, 0.0, 0.0],
        [-(model.beta**2 + n * model.psi), -2.0 * model.zeta * model.beta, n * model.psi * v, 0.0],
        [0.0, 0.0, 0.0, 1.0],
        [-float(n), 0.0, -(1.0 - n * v), -2.0 * model.kappa],
    ])


@lru_cache(maxsize=64)
def _chebyshev(nodes: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Chebyshev points x_j = cos(j pi / N) on [-1, 1], differentiation matrix, weights."""
    j = np.arange(nodes + 1)
    x = np.cos(np.pi * j / nodes)
    c = np.where((j == 0) | (j == nodes), 2.0, 1.0) * (-1.0) ** j
    dx = x[:, None] - x[None, :]
    d = np.outer(c, 1.0 / c) / (dx + np.eye(nodes + 1))
    d = d - np.diag(d.sum(axis=1))
    w = (-1.0) ** j * np.where((j == 0) | (j == nodes), 0.5, 1.0)
    return x, d, w


def _lagrange_row(nodes: int, xi: float) -> np.ndarray:
    """Values at xi of the Lagrange basis on the Chebyshev points (barycentric formula)."""
    x, _, w = _chebyshev(nodes)
    diff = xi - x
    hit = np.abs(diff) < 1e-14
    if hit.any():
        return np.asarray(hit, dtype=float)
    q = w / diff
    return np.asarray(q / q.sum(), dtype=float)


@lru_cache(maxsize=256)
def _generator_parts(
    model: LinearModel, nodes: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """C0, Cv, Cw with generator(omega0, v) = C0 + v Cv + omega0 Cw (size 4 + 2 N).

    Unknowns: y(0) (4 values), then the positions (x, phi) at the Chebyshev nodes
    theta_j = tau_max (x_j - 1) / 2, j = 1..N (theta_N = -tau_max). The node positions of the
    delays relative to tau_max do not depend on omega0, so neither do the interpolation
    weights; only the differentiation rows scale with 1 / tau_max = omega0 / alpha_max.
    """
    n_nodes = nodes
    size = 4 + 2 * n_nodes
    groups = delay_groups(model)
    alpha_max = groups[0][0]
    weights = np.zeros(n_nodes + 1)
    for angle, count in groups:
        weights += count * _lagrange_row(n_nodes, 1.0 - 2.0 * angle / alpha_max)
    b_const = np.zeros((4, 2))
    b_const[1, 0], b_const[3, 0] = model.psi, 1.0
    b_v = np.zeros((4, 2))
    b_v[1, 1], b_v[3, 1] = -model.psi, -1.0
    select = np.zeros((2, 4))
    select[0, 0], select[1, 2] = 1.0, 1.0
    c0 = np.zeros((size, size))
    cv = np.zeros((size, size))
    cw = np.zeros((size, size))
    c0[:4, :4] = _a0(model, 0.0) + weights[0] * b_const @ select
    cv[:4, :4] = _a0(model, 1.0) - _a0(model, 0.0) + weights[0] * b_v @ select
    for k in range(1, n_nodes + 1):
        c0[:4, 4 + 2 * (k - 1): 4 + 2 * k] = weights[k] * b_const
        cv[:4, 4 + 2 * (k - 1): 4 + 2 * k] = weights[k] * b_v
    _, d, _ = _chebyshev(n_nodes)
    scale = 2.0 / alpha_max  # d/dtheta = (2 / tau_max) d/dx, tau_max = alpha_max / omega0
    for j in range(1, n_nodes + 1):
        rows = slice(4 + 2 * (j - 1), 4 + 2 * j)
        cw[rows, :4] = scale * d[j, 0] * select
        for k in range(1, n_nodes + 1):
            cw[rows, 4 + 2 * (k - 1): 4 + 2 * k] = scale * d[j, k] * np.eye(2)
    for m in (c0, cv, cw):
        m.setflags(write=False)
    return c0, cv, cw


def generator_matrix(model_params: Any, omega0: float, v: float, nodes: int) -> np.ndarray:
    """Chebyshev collocation of the infinitesimal generator, size 4 + 2 ``nodes``."""
    model = LinearModel.from_params(model_params)
    _check_point(omega0, v)
    c0, cv, cw = _generator_parts(model, int(nodes))
    matrix: np.ndarray = c0 + v * cv + omega0 * cw
    return matrix


def default_nodes(model_params: Any, omega0: float) -> int:
    """Nodes for converged rightmost roots (``rightmost_roots`` without ``nodes``)."""
    model = LinearModel.from_params(model_params)
    tau_max = model.max_angle / omega0
    return int(min(MAX_ROOT_NODES, 24 + math.ceil(1.5 * FREQUENCY_SCALE * tau_max)))


def chart_nodes(model_params: Any, omega0: Any) -> np.ndarray:
    """Few nodes per chart point (enough for the rightmost roots before the polish)."""
    model = LinearModel.from_params(model_params)
    tau_max = model.max_angle / np.asarray(omega0, dtype=float)
    nodes: np.ndarray = np.clip(np.ceil(4.0 + 0.6 * FREQUENCY_SCALE * tau_max), 6,
                                MAX_NODES).astype(int)
    return nodes


def _check_point(omega0: float, v: float) -> None:
    if not (math.isfinite(omega0) and omega0 > 0):
        raise ConfigError("<operating point>", "omega0", "a finite number > 0", omega0)
    if not math.isfinite(v):
        raise ConfigError("<operating point>", "v", "a finite number", v)


def _sorted_roots(values: Iterable[complex]) -> list[complex]:
    return sorted(values, key=lambda z: (-round(z.real, 12), -z.imag))


def rightmost_roots(
    model_params: Any,
    omega0: float,
    v: float,
    n_roots: int = 6,
    nodes: int | None = None,
) -> list[CharacteristicRoot]:
    """The ``n_roots`` rightmost characteristic roots, by decreasing real part.

    Conjugate pairs appear as two roots (positive imaginary part first). Each is a
    collocation eigenvalue (``nodes`` Chebyshev nodes, default :func:`default_nodes`) polished
    by Newton on f; ``residual`` is the relative residual of f at the root.
    """
    model = LinearModel.from_params(model_params)
    omega0, v = float(omega0), float(v)
    _check_point(omega0, v)
    if n_roots < 1:
        raise ConfigError("<rightmost_roots>", "n_roots", "an integer >= 1", n_roots)
    n_nodes = default_nodes(model, omega0) if nodes is None else int(nodes)
    if not 2 <= n_nodes <= 4 * MAX_NODES:
        raise ConfigError("<rightmost_roots>", "nodes", f"an integer in [2, {4 * MAX_NODES}]",
                          nodes)
    eig = np.linalg.eigvals(generator_matrix(model, omega0, v, n_nodes))
    eig = eig[np.argsort(-eig.real)]
    seeds = eig[: min(eig.size, 2 * n_roots + 8)]
    polished = _newton(model, omega0, v, seeds, NEWTON_ITERATIONS)
    residuals = relative_residual(model, omega0, v, polished)
    found: list[CharacteristicRoot] = []
    for seed, root, res in zip(seeds, polished, residuals):
        if not (np.isfinite(root) and res < 1e-8):
            continue
        root = complex(root)
        if abs(root.imag) <= 1e-12 * (1.0 + abs(root)):
            root = complex(root.real, 0.0)
        if any(abs(root - r.value) <= 1e-8 * (1.0 + abs(root)) for r in found):
            continue
        found.append(CharacteristicRoot(root, float(res), complex(seed)))
    order = _sorted_roots(r.value for r in found)
    by_value = {r.value: r for r in found}
    return [by_value[z] for z in order[:n_roots]]


def spectral_abscissa(
    model_params: Any, omega0: float, v: float, nodes: int | None = None
) -> float:
    """Largest real part of the characteristic roots (< 0: steady drilling is stable)."""
    roots = rightmost_roots(model_params, omega0, v, n_roots=2, nodes=nodes)
    return roots[0].re


# --------------------------------------------------------------------------------- the chart
@dataclass(frozen=True)
class StabilityChart:
    """Spectral abscissa over a grid: ``abscissa[i, j]`` at (omega0[j], v[i])."""

    omega0: np.ndarray
    v: np.ndarray
    abscissa: np.ndarray
    redone_points: int = 0

    @property
    def stable(self) -> np.ndarray:
        """Boolean mask, True where all roots lie in the open left half-plane."""
        return self.abscissa < 0.0

    def as_dict(self) -> dict[str, Any]:
        return {
            "omega0": [float(x) for x in self.omega0],
            "v": [float(x) for x in self.v],
            "abscissa": [[float(x) for x in row] for row in self.abscissa],
        }


CHART_SEEDS = 8  # collocation eigenvalues polished per point
TRACKED_ROOTS = 4  # polished roots (Im >= 0) kept per coarse point to seed its neighbours
CHART_STRIDE = 3  # every CHART_STRIDE-th row and column gets the collocation eigenvalues


def chart_rows(
    model: LinearModel,
    omega0_grid: np.ndarray,
    v_rows: np.ndarray,
    stride: int = CHART_STRIDE,
) -> tuple[np.ndarray, int]:
    """Spectral abscissa on rows ``v_rows`` x columns ``omega0_grid`` (one chart task).

    Points of the coarse sub-grid (every ``stride``-th row and column, and the last ones) get
    the collocation eigenvalues (:func:`chart_nodes` nodes) polished by Newton; a point whose
    rightmost eigenvalue moved under the polish is redone with twice the nodes. Every other
    point is polished from the rightmost roots of the corners of its coarse cell, and is
    computed like a coarse point (its own eigenvalues) when a corner was not trusted or when
    its stability differs from a corner's (near a boundary). Returns the
    (len(v_rows), len(omega0_grid)) abscissa and the number of points that needed eigenvalues
    beyond the coarse grid's first pass. Top-level so a process pool can pickle it.
    """
    omega0_grid = np.asarray(omega0_grid, dtype=float)
    v_rows = np.asarray(v_rows, dtype=float)
    shape = (v_rows.size, omega0_grid.size)
    w_all = np.broadcast_to(omega0_grid[None, :], shape)
    v_all = np.broadcast_to(v_rows[:, None], shape)
    stride = max(1, int(stride))
    coarse_rows = np.unique(np.r_[np.arange(0, shape[0], stride), shape[0] - 1])
    coarse_cols = np.unique(np.r_[np.arange(0, shape[1], stride), shape[1] - 1])
    coarse = np.zeros(shape, dtype=bool)
    coarse[np.ix_(coarse_rows, coarse_cols)] = True

    out = np.full(shape, np.nan)
    tops = np.full(shape + (TRACKED_ROOTS,), np.nan + 0j)
    trusted = np.zeros(shape, dtype=bool)
    out[coarse], tops[coarse], trusted[coarse], redone = _points_by_eigenvalues(
        model, w_all[coarse], v_all[coarse])

    fine = ~coarse
    if fine.any():
        ii, jj = np.nonzero(fine)
        r0 = coarse_rows[np.searchsorted(coarse_rows, ii, side="right") - 1]
        r1 = coarse_rows[np.searchsorted(coarse_rows, ii, side="left")]
        c0 = coarse_cols[np.searchsorted(coarse_cols, jj, side="right") - 1]
        c1 = coarse_cols[np.searchsorted(coarse_cols, jj, side="left")]
        corners = [(r0, c0), (r0, c1), (r1, c0), (r1, c1)]
        seeds = np.concatenate([tops[r, c] for r, c in corners], axis=1)
        valid = np.isfinite(seeds)
        w, v = w_all[fine][:, None], v_all[fine][:, None]
        roots = _newton(model, w, v, seeds, 12)
        res = relative_residual(model, w, v, roots)
        ok = valid & np.isfinite(roots) & (res < CONVERGED_RESIDUAL)
        abscissa = np.where(ok, roots.real, -np.inf).max(axis=1)
        suspect = ~np.isfinite(abscissa)
        for r, c in corners:
            suspect |= ~trusted[r, c] | ((out[r, c] < 0.0) != (abscissa < 0.0))
        out[ii, jj] = abscissa
        if suspect.any():
            si, sj = ii[suspect], jj[suspect]
            out[si, sj], _, _, extra = _points_by_eigenvalues(model, w_all[si, sj],
                                                              v_all[si, sj])
            redone += extra + int(suspect.sum())
    return out, redone


def _points_by_eigenvalues(
    model: LinearModel, omega0: np.ndarray, v: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
    """Abscissa, rightmost roots and trust at the points, from their own eigenvalues.

    Starts with :func:`chart_nodes` nodes and doubles them at the points not yet trusted
    (at most up to ``MAX_NODES``). Returns also how many point evaluations were redone.
    """
    count = omega0.size
    abscissa = np.full(count, np.nan)
    tops = np.full((count, TRACKED_ROOTS), np.nan + 0j)
    trusted = np.zeros(count, dtype=bool)
    nodes = chart_nodes(model, omega0)
    todo = np.ones(count, dtype=bool)
    redone = 0
    for attempt in range(8):
        if not todo.any():
            break
        if attempt:
            redone += int(todo.sum())
        for n_nodes in np.unique(nodes[todo]):
            sel = np.nonzero(todo & (nodes == n_nodes))[0]
            a, t, ok = _abscissa_batch(model, omega0[sel], v[sel], int(n_nodes))
            abscissa[sel], tops[sel], trusted[sel] = a, t, ok
            todo[sel[ok]] = False
        if np.all(nodes[todo] >= MAX_NODES):
            break
        nodes[todo] = np.minimum(2 * nodes[todo], MAX_NODES)
    return abscissa, tops, trusted, redone


def _abscissa_batch(
    model: LinearModel, omega0: np.ndarray, v: np.ndarray, nodes: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Abscissa at points (omega0[k], v[k]) with ``nodes`` nodes.

    Returns the abscissa, the ``TRACKED_ROOTS`` rightmost polished roots with Im >= 0 (NaN
    where fewer converged) and whether the point is trusted (the rightmost eigenvalue
    polished to a root within 1e-3 (1 + |l|) of itself).
    """
    c0, cv, cw = _generator_parts(model, nodes)
    mats = c0[None] + v[:, None, None] * cv[None] + omega0[:, None, None] * cw[None]
    eig = np.linalg.eigvals(mats)
    take = min(CHART_SEEDS, eig.shape[1])
    idx = np.argpartition(-eig.real, take - 1, axis=1)[:, :take]
    seeds = np.take_along_axis(eig, idx, axis=1)
    w2, v2 = omega0[:, None], v[:, None]
    roots = _newton(model, w2, v2, seeds, 12)
    res = relative_residual(model, w2, v2, roots)
    converged = np.isfinite(roots) & (res < CONVERGED_RESIDUAL)
    abscissa = np.where(converged, roots.real, -np.inf).max(axis=1)
    rows = np.arange(seeds.shape[0])
    top = np.argmax(seeds.real, axis=1)
    moved = np.abs(roots[rows, top] - seeds[rows, top])
    trusted = converged[rows, top] & (moved <= 1e-3 * (1.0 + np.abs(seeds[rows, top])))
    trusted &= np.isfinite(abscissa)
    abscissa = np.where(np.isfinite(abscissa), abscissa, seeds.real.max(axis=1))
    # distinct roots folded into Im >= 0 (conjugates are the same seed), rightmost first
    upper = np.where(converged, np.where(roots.imag >= 0, roots, np.conj(roots)), np.nan)
    upper = _sort_by_real(upper)
    dup = np.zeros(upper.shape, dtype=bool)
    dup[:, 1:] = np.abs(upper[:, 1:] - upper[:, :-1]) <= 1e-8 * (1.0 + np.abs(upper[:, 1:]))
    upper = _sort_by_real(np.where(dup, np.nan, upper))
    tops = np.full((seeds.shape[0], TRACKED_ROOTS), np.nan + 0j)
    width = min(TRACKED_ROOTS, upper.shape[1])
    tops[:, :width] = upper[:, :width]
    return abscissa, tops, trusted


def _sort_by_real(values: np.ndarray) -> np.ndarray:
    """Sort each row by decreasing real part, NaN last."""
    real = values.real
    order = np.argsort(np.where(np.isnan(real), np.inf, -real), axis=1, kind="stable")
    return np.take_along_axis(values, order, axis=1)


def _parse_grid(values: Sequence[float] | np.ndarray, name: str) -> np.ndarray:
    grid = np.asarray(values, dtype=float).ravel()
    if grid.size == 0 or not np.all(np.isfinite(grid)):
        raise ConfigError("<stability chart>", name, "a non-empty grid of finite numbers",
                          values)
    return grid


def stability_chart(
    model_params: Any,
    omega0_grid: Sequence[float] | np.ndarray,
    v_grid: Sequence[float] | np.ndarray,
    executor: Executor | None = None,
    workers: int | None = None,
    progress: Callable[[int, int], None] | None = None,
    rows_per_task: int | None = None,
) -> StabilityChart:
    """Spectral abscissa over the grid (rows follow ``v_grid``, columns ``omega0_grid``).

    The rows are cut into blocks, one task per block, submitted to ``executor`` (any
    ``concurrent.futures.Executor``: a process pool, a thread pool, a Dask client's
    ``get_executor()``). Without one, a ``ProcessPoolExecutor(workers)`` is made and shut
    down (``workers=1``: computed in this process). ``progress(rows_done, rows_total)`` is
    called in this thread as blocks finish.
    """
    model = LinearModel.from_params(model_params)
    omega0 = _parse_grid(omega0_grid, "omega0")
    v = _parse_grid(v_grid, "v")
    if np.any(omega0 <= 0):
        raise ConfigError("<stability chart>", "omega0", "values > 0", float(omega0.min()))
    if workers is not None and workers < 1:
        raise ConfigError("<stability chart>", "workers", "an integer >= 1", workers)
    n_workers = workers or (getattr(executor, "_max_workers", None) or os.cpu_count() or 1)
    if rows_per_task is None:
        rows_per_task = max(1, math.ceil(v.size / (4 * n_workers)))
    blocks = [np.arange(i, min(i + rows_per_task, v.size)) for i in
              range(0, v.size, rows_per_task)]
    abscissa = np.empty((v.size, omega0.size))
    redone = 0
    done_rows = 0
    if executor is None and n_workers == 1:
        for rows in blocks:
            abscissa[rows], r = chart_rows(model, omega0, v[rows])
            redone += r
            done_rows += rows.size
            if progress is not None:
                progress(done_rows, v.size)
        return StabilityChart(omega0, v, abscissa, redone)
    own = executor is None
    pool: Executor = ProcessPoolExecutor(max_workers=n_workers) if own else executor  # type: ignore[assignment]
    try:
        futures: dict[Future[tuple[np.ndarray, int]], np.ndarray] = {
            pool.submit(chart_rows, model, omega0, v[rows]): rows for rows in blocks
        }
        for fut in as_completed(futures):
            rows = futures[fut]
            abscissa[rows], r = fut.result()
            redone += r
            done_rows += rows.size
            if progress is not None:
                progress(done_rows, v.size)
    finally:
        if own:
            pool.shutdown(wait=True, cancel_futures=True)
    return StabilityChart(omega0, v, abscissa, redone)
