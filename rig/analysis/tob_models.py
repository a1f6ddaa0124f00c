"""Named torque-on-bit (TOB) models and their least-squares fit to TOB against speed.

The seed (Wiercigroch et al. 2017, Section 3.2) shows the rig's TOB curves but not the fitted
formula, so every model here is an assumption, chosen by name in ``config/analysis.yaml``:

- ``stribeck_viscous``: T(w) = Tc + (Ts - Tc) exp(-|w/ws|^delta) + b |w|
  (Stribeck curve with a viscous term, as used for the Eindhoven rig by Mihajlovic et al.);
- ``stribeck_exp_viscous``: the same with delta = 1;
- ``friction_coefficient``: T(w) = (mu_c + (mu_s - mu_c) exp(-gamma_b |w|)) W r + b |w|
  (a friction coefficient times WOB W times the bit radius r, Navarro-Lopez type).

Speeds are in rad/s, torques in N m, WOB in N.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from rig.config.analysis import ParameterSpec

Array = NDArray[np.float64]


@dataclass(frozen=True, slots=True)
class TobModel:
    """A TOB model: ``evaluate(speed_rad_s, params, wob_N, constants) -> torque_Nm``."""

    name: str
    formula: str
    parameter_names: tuple[str, ...]
    constant_names: tuple[str, ...]
    evaluate: Callable[[Array, Sequence[float], Array, Mapping[str, float]], Array]


def _stribeck_viscous(w: Array, p: Sequence[float], wob: Array,
                      c: Mapping[str, float]) -> Array:
    tc, ts, ws, delta, b = p
    aw = np.abs(w)
    return tc + (ts - tc) * np.exp(-np.power(aw / ws, delta)) + b * aw


def _stribeck_exp_viscous(w: Array, p: Sequence[float], wob: Array,
                          c: Mapping[str, float]) -> Array:
    tc, ts, ws, b = p
    aw = np.abs(w)
    return tc + (ts - tc) * np.exp(-aw / ws) + b * aw


def _friction_coefficient(w: Array, p: Sequence[float], wob: Array,
                          c: Mapping[str, float]) -> Array:
    mu_c, mu_s, gamma_b, b = p
    aw = np.abs(w)
    return (mu_c + (mu_s - mu_c) * np.exp(-gamma_b * aw)) * wob * c["bit_radius_m"] + b * aw


TOB_MODELS: dict[str, TobModel] = {
    m.name: m
    for m in (
        TobModel("stribeck_viscous", "T = Tc + (Ts - Tc) exp(-|w/ws|^delta) + b |w|",
                 ("Tc_Nm", "Ts_Nm", "ws_rad_s", "delta", "b_Nm_s_per_rad"), (),
                 _stribeck_viscous),
        TobModel("stribeck_exp_viscous", "T = Tc + (Ts - Tc) exp(-|w/ws|) + b |w|",
                 ("Tc_Nm", "Ts_Nm", "ws_rad_s", "b_Nm_s_per_rad"), (), _stribeck_exp_viscous),
        TobModel("friction_coefficient",
                 "T = (mu_c + (mu_s - mu_c) exp(-gamma_b |w|)) W r_bit + b |w|",
                 ("mu_c", "mu_s", "gamma_b_s_per_rad", "b_Nm_s_per_rad"), ("bit_radius_m",),
                 _friction_coefficient),
    )
}


@dataclass(frozen=True, slots=True)
class TobFit:
    """Result of fitting one TOB model to the points of one WOB."""

    model: str
    formula: str
    parameters: dict[str, float]
    uncertainties: dict[str, float]    # one standard deviation, sqrt(diag(covariance))
    covariance: list[list[float]]
    at_bound: list[str]                # parameters that ended on a bound (uncertainty unreliable)
    n_points: int
    dof: int
    rss: float                         # residual sum of squares (N m)^2
    rmse_Nm: float
    r_squared: float
    reduced_chi2: float                # with the given sigmas; rss / dof without them
    sigma_given: bool
    success: bool
    message: str

    def predict(self, speed_rad_s: ArrayLike, wob_N: ArrayLike | float = 0.0,
                constants: Mapping[str, float] | None = None) -> Array:
        model = TOB_MODELS[self.model]
        w = np.asarray(speed_rad_s, dtype=float)
        wob = np.broadcast_to(np.asarray(wob_N, dtype=float), w.shape)
        return model.evaluate(w, [self.parameters[n] for n in model.parameter_names], wob,
                              constants or {})

    def to_dict(self) -> dict[str, object]:
        return {
            "model": self.model, "formula": self.formula, "parameters": self.parameters,
            "uncertainties": self.uncertainties, "covariance": self.covariance,
            "at_bound": self.at_bound, "n_points": self.n_points, "dof": self.dof,
            "rss": self.rss, "rmse_Nm": self.rmse_Nm, "r_squared": self.r_squared,
            "reduced_chi2": self.reduced_chi2, "sigma_given": self.sigma_given,
            "success": self.success, "message": self.message,
        }


def _data_driven_start(name: str, w: Array, t: Array, specs: Sequence[ParameterSpec],
                       wob: Array, constants: Mapping[str, float]) -> list[float]:
    """A second starting point from the data (low-speed level, high-speed level and slope)."""
    order = np.argsort(np.abs(w))
    aw, ts = np.abs(w)[order], t[order]
    start = {s.name: s.start for s in specs}
    t_low = float(ts[0])
    t_min = float(np.min(ts))
    w_span = float(max(aw[-1] - aw[0], 1e-9))
    slope = float((ts[-1] - t_min) / w_span) if len(ts) > 1 else 0.0
    w_mid = float(np.median(aw)) or 1.0
    if name in ("stribeck_viscous", "stribeck_exp_viscous"):
        start.update(Tc_Nm=t_min, Ts_Nm=t_low, ws_rad_s=w_mid / 2, b_Nm_s_per_rad=slope)
    elif name == "friction_coefficient":
        scale = float(np.mean(wob)) * constants.get("bit_radius_m", 1.0) or 1.0
        start.update(mu_c=t_min / scale, mu_s=t_low / scale, gamma_b_s_per_rad=2.0 / w_mid,
                     b_Nm_s_per_rad=slope)
    return [min(max(start[s.name], s.lower), s.upper) for s in specs]


def fit_tob_model(name: str, speed_rad_s: ArrayLike, torque_Nm: ArrayLike,
                  specs: Sequence[ParameterSpec], *, sigma_Nm: ArrayLike | None = None,
                  wob_N: ArrayLike | float = 0.0,
                  constants: Mapping[str, float] | None = None) -> TobFit:
    """Fit model ``name`` by bounded nonlinear least squares (scipy ``curve_fit``, trf).

    With ``sigma_Nm`` the residuals are weighted and the covariance is absolute (the sigmas are
    taken as true standard deviations); without, the covariance is scaled by rss/dof. Two
    starting points are tried (the configured one and one from the data); the better is kept.
    """
    import warnings

    from scipy.optimize import OptimizeWarning, curve_fit

    model = TOB_MODELS[name]
    constants = dict(constants or {})
    w = np.asarray(speed_rad_s, dtype=float).ravel()
    t = np.asarray(torque_Nm, dtype=float).ravel()
    wob = np.broadcast_to(np.asarray(wob_N, dtype=float), w.shape).astype(float)
    if w.shape != t.shape:
        raise ValueError(f"speed and torque differ in length: {w.size} != {t.size}")
    keep = np.isfinite(w) & np.isfinite(t)
    sigma = None
    if sigma_Nm is not None:
        sigma = np.broadcast_to(np.asarray(sigma_Nm, dtype=float), w.shape).astype(float)
        keep &= np.isfinite(sigma) & (sigma > 0)
        sigma = sigma[keep]
    w, t, wob = w[keep], t[keep], wob[keep]
    n, k = w.size, len(specs)
    names = [s.name for s in specs]
    lower = np.array([s.lower for s in specs])
    upper = np.array([s.upper for s in specs])

    def f(x: Array, *p: float) -> Array:
        return model.evaluate(x, p, wob, constants)

    nan = float("nan")
    if n < k:
        return TobFit(name, model.formula, {s: nan for s in names}, {s: nan for s in names},
                      [[nan] * k for _ in range(k)], [], n, n - k, nan, nan, nan, nan,
                      sigma is not None, False, f"{n} points for {k} parameters")
    best = None
    starts = [[s.start for s in specs], _data_driven_start(name, w, t, specs, wob, constants)]
    for p0 in starts:
        try:
            with warnings.catch_warnings():   # an undetermined covariance is reported as inf
                warnings.simplefilter("ignore", OptimizeWarning)
                popt, pcov = curve_fit(f, w, t, p0=p0, sigma=sigma,
                                       absolute_sigma=sigma is not None, bounds=(lower, upper),
                                       method="trf", max_nfev=20000)
        except (RuntimeError, ValueError) as err:
            last_error = str(err)
            continue
        resid = t - f(w, *popt)
        cost = float(np.sum((resid / sigma) ** 2)) if sigma is not None else \
            float(np.sum(resid ** 2))
        if best is None or cost < best[2]:
            best = (popt, pcov, cost)
    if best is None:
        return TobFit(name, model.formula, {s: nan for s in names}, {s: nan for s in names},
                      [[nan] * k for _ in range(k)], [], n, n - k, nan, nan, nan, nan,
                      sigma is not None, False, last_error)
    popt, pcov, cost = best
    resid = t - f(w, *popt)
    rss = float(np.sum(resid ** 2))
    dof = n - k
    tss = float(np.sum((t - t.mean()) ** 2))
    span = upper - lower
    tol = 1e-6 * np.where(np.isfinite(span), span, 1.0)
    at_bound = [nm for nm, p, lo, hi, tl in zip(names, popt, lower, upper, tol)
                if p - lo <= tl or hi - p <= tl]
    pcov = np.asarray(pcov, dtype=float)
    return TobFit(
        model=name, formula=model.formula,
        parameters={nm: float(p) for nm, p in zip(names, popt)},
        uncertainties={nm: float(np.sqrt(v)) if v >= 0 else nan
                       for nm, v in zip(names, np.diag(pcov))},
        covariance=pcov.tolist(), at_bound=at_bound, n_points=n, dof=dof, rss=rss,
        rmse_Nm=float(np.sqrt(rss / n)),
        r_squared=float(1.0 - rss / tss) if tss > 0 else nan,
        reduced_chi2=float(cost / dof) if dof > 0 else nan,
        sigma_given=sigma is not None, success=True, message="ok",
    )
