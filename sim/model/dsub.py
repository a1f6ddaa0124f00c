"""D-subdivision: the curves in the (omega0, v) plane where a characteristic root is on i R.

The characteristic function (``sim.model.stability``) is linear in v,

    f(l) = A(l) B(l) + psi S(l) B(l) - v S(l) A(l),

so on l = i w a root exists for

    v(w) = B / S + psi B / A,      A = beta^2 - w^2 + 2 i zeta beta w,  B = 1 - w^2 + 2 i kappa w,

and the point is a boundary point where v(w) is real. S depends on w and omega0 only through
u = w / omega0 (S = sum_i (1 - exp(-i alpha_i u))), so for a fixed u, with 1/S = s_r + i s_i,

    Im v |A|^2 = [(1 - w^2) s_i + 2 kappa w s_r] |A|^2
                 + psi [2 kappa w (beta^2 - w^2) - 2 zeta beta w (1 - w^2)]

is a polynomial of degree 6 in w. Its positive real roots w give boundary points
omega0 = w / u, v = Re v(w). Sweeping u traces the boundary curves, for any blade angles.

For uniform blades (S = n (1 - exp(-i theta)), theta = w tau = 2 pi u / n) the curves are the
classical lobes, one per theta in (2 pi k, 2 pi (k + 1)); there is a closed form
(:func:`uniform_lobe`): cot(theta / 2) = (Im B + 2 n psi Im(B/A)) / Re B.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from sim.model.stability import LinearModel, delay_groups

__all__ = ["BoundaryCurve", "blade_sum", "boundary_curves", "boundary_points_for_u",
           "torsional_limit", "uniform_lobe"]


@dataclass(frozen=True)
class BoundaryCurve:
    """One branch of the D-subdivision: roots i omega at the points (omega0, v).

    ``u`` = omega / omega0 along the branch. ``lobe`` is floor(omega tau_max / 2 pi) at the branch's first point (for uniform blades
    the lobe number k of the seed: omega tau in (2 pi k, 2 pi (k + 1))).
    """

    omega: np.ndarray
    omega0: np.ndarray
    v: np.ndarray
    lobe: int
    u: np.ndarray

    def __len__(self) -> int:
        return int(self.omega.size)



#: the three labelled points of the seed's Fig. 3, (omega0, v)
SEED_POINTS: tuple[tuple[float, float], ...] = ((7.336, 0.6417), (9.170, 1.401), (2.934, 1.099))


def blade_sum(model_params: Any, u: Any) -> Any:
    """S = sum_i (1 - exp(-i alpha_i u)) at l = i w, u = w / omega0 (broadcasts over u)."""
    model = LinearModel.from_params(model_params)
    u = np.asarray(u, dtype=float)
    s = np.zeros(u.shape, dtype=complex)
    for angle, count in delay_groups(model):
        s = s + count * (1.0 - np.exp(-1j * angle * u))
    return s


def _inverse_blade_sum(model: LinearModel, u: np.ndarray) -> np.ndarray:
    s = blade_sum(model, u)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.asarray(1.0 / s)


def _v_on_axis(model: LinearModel, omega: np.ndarray, inv_s: np.ndarray) -> np.ndarray:
    """v(w) = B/S + psi B/A (complex) at l = i w."""
    lam = 1j * omega
    a = lam * lam + 2.0 * model.zeta * model.beta * lam + model.beta**2
    b = lam * lam + 2.0 * model.kappa * lam + 1.0
    return np.asarray(b * inv_s + model.psi * b / a)


def boundary_points_for_u(
    model_params: Any, u: np.ndarray, omega_max: float = 60.0
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """All boundary points for the given values of u = omega / omega0.

    Returns flat arrays (index into u, omega, omega0, v) of the positive real roots omega
    (<= ``omega_max``) of the degree-6 polynomial of the module docstring.
    """
    model = LinearModel.from_params(model_params)
    u = np.asarray(u, dtype=float).ravel()
    inv_s = _inverse_blade_sum(model, u)
    keep = np.isfinite(inv_s) & (np.abs(inv_s) < 1e8)
    sr, si = inv_s.real, inv_s.imag
    b2, zb, k = model.beta**2, model.zeta * model.beta, model.kappa
    # |A|^2 = w^4 + (4 zeta^2 beta^2 - 2 beta^2) w^2 + beta^4 (ascending powers)
    q = np.array([b2 * b2, 0.0, 4.0 * zb * zb - 2.0 * b2, 0.0, 1.0])
    r = model.psi * np.array([0.0, 2.0 * k * b2 - 2.0 * zb, 0.0, 2.0 * zb - 2.0 * k])
    coeffs = np.zeros((u.size, 7))
    lin = np.stack([si, 2.0 * k * sr, -si], axis=1)  # (1 - w^2) s_i + 2 kappa w s_r
    for i in range(3):
        coeffs[:, i: i + 5] += lin[:, i: i + 1] * q[None, :]
    coeffs[:, :4] += r[None, :]
    lead = coeffs[:, 6]
    scale = np.abs(coeffs).max(axis=1)
    keep &= np.abs(lead) > 1e-13 * np.where(scale > 0, scale, 1.0)
    idx = np.nonzero(keep)[0]
    if idx.size == 0:
        empty = np.zeros(0)
        return empty.astype(int), empty, empty, empty
    monic = coeffs[idx, :6] / lead[idx, None]
    companion = np.zeros((idx.size, 6, 6))
    companion[:, 1:, :-1] = np.eye(5)
    companion[:, :, -1] = -monic
    roots = np.linalg.eigvals(companion)
    real = (np.abs(roots.imag) <= 1e-7 * (1.0 + np.abs(roots))) & (roots.real > 1e-9)
    real &= roots.real <= omega_max
    which, col = np.nonzero(real)
    omega = roots[which, col].real
    poly = coeffs[idx[which]]
    for _ in range(3):  # Newton polish of the real roots on the polynomial
        p = np.zeros_like(omega)
        dp = np.zeros_like(omega)
        for c in range(6, -1, -1):
            dp = dp * omega + p
            p = p * omega + poly[:, c]
        with np.errstate(divide="ignore", invalid="ignore"):
            step = np.where(dp != 0, p / dp, 0.0)
        omega = omega - np.where(np.isfinite(step), step, 0.0)
    u_idx = idx[which]
    v = _v_on_axis(model, omega, inv_s[u_idx]).real
    omega0 = omega / u[u_idx]
    good = np.isfinite(v) & (omega > 0)
    return u_idx[good], omega[good], omega0[good], v[good]


def boundary_curves(
    model_params: Any,
    omega0_range: tuple[float, float] = (0.5, 12.0),
    v_range: tuple[float, float] = (0.0, 2.0),
    omega_max: float = 30.0,
    samples_per_lobe: int = 100,
    max_step: float = 0.004,
    max_refinements: int = 24,
) -> list[BoundaryCurve]:
    """D-subdivision curves that pass through the window omega0_range x v_range.

    u = omega / omega0 is swept over (0, omega_max / omega0_lo] with ``samples_per_lobe``
    samples per 2 pi / alpha_max; the roots for consecutive u are linked into branches by
    nearest omega. Points are kept inside the window widened by 5 % on each side, and a
    branch is split where it leaves it. Segments longer than ``max_step`` (in units of the
    window's width and height) are refined by bisection in u, ``max_refinements`` times.
    """
    model = LinearModel.from_params(model_params)
    lo, hi = float(omega0_range[0]), float(omega0_range[1])
    vlo, vhi = float(v_range[0]), float(v_range[1])
    if not (0 < lo < hi) or not (vlo < vhi):
        raise ValueError(f"boundary_curves: bad window {omega0_range} x {v_range}")
    alpha_max = max(a for a, _ in delay_groups(model))
    lobe_width = 2.0 * math.pi / alpha_max
    u_max = omega_max / lo
    count = max(200, int(samples_per_lobe * u_max / lobe_width))
    u = np.linspace(u_max / count, u_max, count)
    window = (lo, hi, vlo, vhi)
    curves: list[BoundaryCurve] = []
    u_pts, omega, omega0, v = _points_at(model, u, omega_max)
    for _ in range(max_refinements + 1):
        curves = _link(np.searchsorted(u, u_pts), omega, omega0, v, u, alpha_max)
        extra = [_refinements(c, u, window, max_step) for c in curves]
        new_u = np.unique(np.concatenate(extra)) if extra else np.zeros(0)
        new_u = new_u[~np.isin(new_u, u)]
        if new_u.size == 0:
            break
        more = _points_at(model, new_u, omega_max)
        u = np.unique(np.concatenate([u, new_u]))
        u_pts, omega, omega0, v = (np.concatenate([old, add]) for old, add in
                                   zip((u_pts, omega, omega0, v), more))
    pieces: list[BoundaryCurve] = []
    for c in curves:
        pieces.extend(_clip(c, window))
    return pieces


def _points_at(
    model: LinearModel, u: np.ndarray, omega_max: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    u_idx, omega, omega0, v = boundary_points_for_u(model, u, omega_max)
    return u[u_idx], omega, omega0, v


def _refinements(
    curve: BoundaryCurve, u: np.ndarray, window: tuple[float, float, float, float],
    max_step: float,
) -> np.ndarray:
    """New u samples for a branch: midpoints of its long segments that touch the window,
    and towards the samples before its first and after its last point (to find where it
    goes: a fold, or omega to infinity where the leading coefficient vanishes)."""
    lo, hi, vlo, vhi = window
    width, height = hi - lo, vhi - vlo
    out: list[np.ndarray] = []
    if len(curve) >= 2:
        w0, vv = curve.omega0, curve.v
        step = np.hypot(np.diff(w0) / width, np.diff(vv) / height)
        rel = np.abs(np.diff(curve.omega)) / (1.0 + curve.omega[:-1])
        touches = ((np.maximum(w0[:-1], w0[1:]) >= lo) & (np.minimum(w0[:-1], w0[1:]) <= hi)
                   & (np.maximum(vv[:-1], vv[1:]) >= vlo) & (np.minimum(vv[:-1], vv[1:]) <= vhi))
        long = touches & ((step > max_step) | (rel > 0.02))
        out.append(0.5 * (curve.u[:-1][long] + curve.u[1:][long]))
    for end, side in ((0, -1), (-1, 1)):
        k = int(np.searchsorted(u, curve.u[end]))
        j = k + side
        if 0 <= j < u.size:
            out.append(np.array([0.5 * (u[k] + u[j])]))
    return np.concatenate(out) if out else np.zeros(0)


def _clip(curve: BoundaryCurve, window: tuple[float, float, float, float]) -> list[BoundaryCurve]:
    """Pieces of a branch inside the window widened by 5 %, with one point beyond each end."""
    lo, hi, vlo, vhi = window
    wpad, vpad = 0.05 * (hi - lo), 0.05 * (vhi - vlo)
    inside = ((curve.omega0 >= lo - wpad) & (curve.omega0 <= hi + wpad)
              & (curve.v >= vlo - vpad) & (curve.v <= vhi + vpad))
    pieces = []
    edges = np.diff(np.r_[0, inside.astype(int), 0])
    for start, stop in zip(np.nonzero(edges == 1)[0], np.nonzero(edges == -1)[0]):
        a, b = max(0, int(start) - 1), min(len(curve), int(stop) + 1)
        if b - a >= 2:
            sl = slice(a, b)
            pieces.append(BoundaryCurve(curve.omega[sl], curve.omega0[sl], curve.v[sl],
                                        curve.lobe, curve.u[sl]))
    return pieces


def _link(
    u_idx: np.ndarray,
    omega: np.ndarray,
    omega0: np.ndarray,
    v: np.ndarray,
    u: np.ndarray,
    alpha_max: float,
) -> list[BoundaryCurve]:
    """Link the points of consecutive u samples into branches (nearest omega).

    Runs of consecutive u samples with the same number of roots, each within tolerance of
    the root of the same rank before, are matched in order (vectorised); at the other
    samples the branches are matched greedily by nearest omega.
    """
    if omega.size == 0:
        return []
    order = np.lexsort((omega, u_idx))
    ui, om = u_idx[order], omega[order]
    groups_u, starts, counts = np.unique(ui, return_index=True, return_counts=True)
    n_groups = groups_u.size
    group_of = np.repeat(np.arange(n_groups), counts)
    rank = np.arange(order.size) - starts[group_of]
    tol = 0.2 + 0.2 * om
    cont = np.zeros(n_groups, dtype=bool)
    if n_groups > 1:
        same = np.r_[False, (groups_u[1:] == groups_u[:-1] + 1) & (counts[1:] == counts[:-1])]
        ok = np.ones(order.size, dtype=bool)
        pts = np.nonzero(same[group_of])[0]
        prev = pts - counts[group_of[pts]]
        ok[pts] = np.abs(om[pts] - om[prev]) <= tol[prev]
        cont = same & np.logical_and.reduceat(ok, starts)
    segment = np.cumsum(~cont) - 1
    piece = segment[group_of] * 64 + rank
    piece_ids = np.unique(piece)
    by_piece = np.argsort(piece, kind="stable")
    bounds = np.r_[np.searchsorted(piece[by_piece], piece_ids), order.size]
    members = {int(pid): by_piece[bounds[k]: bounds[k + 1]] for k, pid in enumerate(piece_ids)}
    following: dict[int, int] = {}
    seg_start_groups = np.nonzero(~cont)[0]
    for g in seg_start_groups[1:]:
        if groups_u[g] != groups_u[g - 1] + 1:
            continue  # a gap in u: every branch ends
        before = [int(segment[g - 1]) * 64 + r for r in range(counts[g - 1])]
        after = [int(segment[g]) * 64 + r for r in range(counts[g])]
        pairs = sorted(
            (abs(om[members[b][-1]] - om[members[a][0]]), b, a) for b in before for a in after
        )
        used_b: set[int] = set()
        used_a: set[int] = set()
        for dist, b_id, a_id in pairs:
            if b_id in used_b or a_id in used_a or dist > tol[members[b_id][-1]]:
                continue
            following[b_id] = a_id
            used_b.add(b_id)
            used_a.add(a_id)
    heads = [int(p) for p in piece_ids if int(p) not in set(following.values())]
    curves: list[BoundaryCurve] = []
    for head in heads:
        chain = [members[head]]
        nxt = following.get(head)
        while nxt is not None:
            chain.append(members[nxt])
            nxt = following.get(nxt)
        ix = order[np.concatenate(chain)]
        if ix.size >= 2:
            curves.append(_close(list(ix), omega, omega0, v, u, u_idx, alpha_max))
    return curves


def _close(
    branch: list[int],
    omega: np.ndarray,
    omega0: np.ndarray,
    v: np.ndarray,
    u: np.ndarray,
    u_idx: np.ndarray,
    alpha_max: float,
) -> BoundaryCurve:
    ix = np.asarray(branch, dtype=int)
    lobe = math.floor(u[u_idx[ix[0]]] * alpha_max / (2.0 * math.pi))
    return BoundaryCurve(omega[ix].copy(), omega0[ix].copy(), v[ix].copy(), lobe,
                         u[u_idx[ix]].copy())


def uniform_lobe(
    model_params: Any, lobe: int, omega: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Closed form of lobe k for uniform blades: (omega0(w), v(w)) for crossing frequencies w.

    theta = w tau = 2 (arccot(c) + k pi) with c = (Im B + 2 n psi Im(B/A)) / Re B, then
    omega0 = 2 pi w / (n theta) and v = Re v(w). Raises ``ValueError`` for non-uniform blades.
    """
    model = LinearModel.from_params(model_params)
    groups = delay_groups(model)
    if len(groups) != 1:
        raise ValueError("uniform_lobe: the blades are not uniform")
    n = groups[0][1]
    omega = np.asarray(omega, dtype=float)
    lam = 1j * omega
    a = lam * lam + 2.0 * model.zeta * model.beta * lam + model.beta**2
    b = lam * lam + 2.0 * model.kappa * lam + 1.0
    c = (b.imag + 2.0 * n * model.psi * (b / a).imag) / b.real
    half = math.pi / 2.0 - np.arctan(c) + lobe * math.pi  # arccot in (0, pi), plus k pi
    theta = 2.0 * half
    omega0 = 2.0 * math.pi * omega / (n * theta)
    cot = 1.0 / np.tan(half)
    v = (b.real / 2.0 + b.imag * cot / 2.0) / n + model.psi * (b / a).real
    return omega0, v


def torsional_limit(
    model_params: Any, omega0: float, band: tuple[float, float] = (0.5, 1.5), samples: int = 2001
) -> tuple[float, float]:
    """The torsional mode's stability limit at ``omega0``: (crossing frequency w, v).

    The D-subdivision boundary point at this omega0 whose crossing frequency lies in ``band``
    (around the torsional natural frequency, 1 in these units) with the smallest v >= 0:
    Im v(w) = 0 located by bisection between sign changes on ``samples`` points of the band
    (sign changes across poles of 1/S, where |Im v| does not become small, are skipped).
    Raises ``ValueError`` when the band holds no boundary point.
    """
    model = LinearModel.from_params(model_params)
    if not (omega0 > 0 and math.isfinite(omega0)):
        raise ValueError(f"omega0: expected a speed > 0, found {omega0!r}")

    def v_of(w: np.ndarray) -> np.ndarray:
        return _v_on_axis(model, w, _inverse_blade_sum(model, w / omega0))

    w = np.linspace(band[0], band[1], samples)
    im = v_of(w).imag
    cross = np.nonzero(np.isfinite(im[:-1]) & np.isfinite(im[1:])
                       & (np.sign(im[:-1]) != np.sign(im[1:])))[0]
    lo, hi = w[cross], w[cross + 1]
    f_lo = im[cross]
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        f_mid = v_of(mid).imag
        left = np.sign(f_mid) == np.sign(f_lo)
        lo = np.where(left, mid, lo)
        f_lo = np.where(left, f_mid, f_lo)
        hi = np.where(left, hi, mid)
    root = 0.5 * (lo + hi)
    value = v_of(root)
    scale = np.abs(value.real) + 1.0
    good = (np.abs(value.imag) <= 1e-8 * scale) & (value.real >= 0)
    if not good.any():
        raise ValueError(f"torsional_limit: no boundary point with w in {band} at "
                         f"omega0 = {omega0:g}")
    best = int(np.argmin(np.where(good, value.real, np.inf)))
    return float(root[best]), float(value.real[best])
