"""The figure of a sweep store: the regime map and four severity maps.

Left: each grid point coloured by its regime, the linear D-subdivision curves of the same
model on top (``sim.model.dsub``), the seed's three Fig. 3 points, and a mark where the
nonlinear result and the linear chart disagree: an oscillation where steady drilling is
linearly stable (a subcritical region, or an attractor that coexists with steady drilling),
or decay where it is linearly unstable (growth too slow for the run, or a point on the
boundary). Right: stick fraction, bounce fraction, max bit speed / omega0 and amplitude.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from rig.sweep.classify import DECAYS, REGIMES
from rig.sweep.errors import StoreError
from rig.sweep.grid import Grid
from rig.sweep.store import SweepStore
from sim.model.dsub import SEED_POINTS

REGIME_COLOURS = ("#eef4fb", "#9ecae1", "#fdae6b", "#a1d99b", "#de2d26")
SEVERITY = (
    ("stick_fraction", "stick fraction", "Oranges"),
    ("bounce_fraction", "bounce fraction", "Greens"),
    ("max_speed_ratio", r"max bit speed / $\omega_0$", "viridis"),
    ("amplitude", r"amplitude of $\varphi'/\omega_0$", "magma"),
)


def overlay_seed_points(ax: Any, window: Any, handles: list[Any],
                        points: tuple[tuple[float, float], ...] = SEED_POINTS,
                        ms: float = 7.0) -> None:
    """The seed's Fig. 3 points, numbered, inside ``window`` (and their legend entry)."""
    from matplotlib.lines import Line2D

    for k, (pw, pv) in enumerate(points, 1):
        if window[0][0] <= pw <= window[0][1] and window[1][0] <= pv <= window[1][1]:
            ax.plot(pw, pv, marker="o", ms=ms, mfc="white", mec="black", mew=1.4, zorder=5)
            ax.annotate(str(k), (pw, pv), xytext=(6, 5), textcoords="offset points",
                        fontsize=11, fontweight="bold")
    handles.append(Line2D([], [], ls="", marker="o", mfc="white", mec="black",
                          label="seed Fig. 3 points 1-3"))


def _model(settings: dict[str, Any]) -> Any:
    from sim.model.params import ModelParams

    raw = dict(settings["model"])
    angles = tuple(math.radians(a) for a in raw.pop("blade_angles_deg"))
    return ModelParams(blade_angles_rad=angles, **raw)


def _edges(values: np.ndarray) -> np.ndarray:
    """Cell edges around grid values (a single value gets a cell of width 1 % or 0.1)."""
    if values.size == 1:
        half = max(abs(float(values[0])) * 0.01, 0.05)
        return np.array([values[0] - half, values[0] + half])
    mid = 0.5 * (values[1:] + values[:-1])
    return np.concatenate([[2 * values[0] - mid[0]], mid, [2 * values[-1] - mid[-1]]])


def _field(table: Any, grid: Grid, name: str) -> np.ndarray:
    out = np.full(grid.shape, np.nan)
    i = table.column("i_v").to_numpy()
    j = table.column("j_omega0").to_numpy()
    out[i, j] = table.column(name).to_numpy().astype(float)
    return out


def _mark_second_start(ax: Any, table: Any, grid: Grid, handles: list[Any],
                       settings: dict[str, Any]) -> None:
    """Points whose two starts settle on different attractors; points still growing."""
    from matplotlib.lines import Line2D

    vv, ww = np.meshgrid(grid.v.values, grid.omega0.values, indexing="ij")
    both = _field(table, grid, "coexisting") > 0.5
    growing = _field(table, grid, "settled") < 0.5
    p2 = float(settings.get("second_perturb", 0.0))
    n = int(both.sum())
    ax.plot(ww[both], vv[both], ls="", marker="D", mfc="none", mec="#6a00a8", mew=1.6, ms=8)
    handles.append(Line2D([], [], ls="", marker="D", mfc="none", mec="#6a00a8", mew=1.6,
                          label=f"two attractors: from phi'(0) = omega0 (1 {'-' if p2 < 0 else '+'}"
                          f" {abs(p2):g}) the run settles elsewhere ({n} point{'s' * (n != 1)})"))
    if growing.any():
        ax.plot(ww[growing], vv[growing], ls="", marker=".", color="#444444", ms=4)
        handles.append(Line2D([], [], ls="", marker=".", color="#444444",
                              label="still growing at the end (run longer)"))


def plot_store(store: SweepStore, path: str | Path) -> None:
    """Write the figure of ``store`` (PNG, Agg backend) to ``path``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.colors import BoundaryNorm, ListedColormap
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    from sim.model.dsub import boundary_curves

    settings = store.settings
    grid = Grid.from_dict(settings["grid"])
    table = store.read()
    model = _model(settings)
    w_edges, v_edges = _edges(grid.omega0.values), _edges(grid.v.values)
    window = ((float(w_edges[0]), float(w_edges[-1])), (float(max(v_edges[0], 0.0)),
                                                        float(v_edges[-1])))
    if window[0][0] <= 0:
        window = ((float(grid.omega0.values[0]) * 0.5, window[0][1]), window[1])
    try:
        curves = boundary_curves(model, *window)
    except ValueError:
        curves = []

    fig = plt.figure(figsize=(15.0, 7.8), dpi=110)
    gs = fig.add_gridspec(2, 4, width_ratios=(1.35, 1.35, 1.0, 1.0))
    ax = fig.add_subplot(gs[:, :2])
    codes = _field(table, grid, "regime_code")
    cmap = ListedColormap(REGIME_COLOURS)
    norm = BoundaryNorm(np.arange(-0.5, len(REGIMES) + 0.5), cmap.N)
    ax.pcolormesh(w_edges, v_edges, np.ma.masked_invalid(codes), cmap=cmap, norm=norm,
                  shading="flat")
    present = sorted({int(c) for c in codes[np.isfinite(codes)]})
    handles: list[Any] = [Patch(facecolor=REGIME_COLOURS[c], edgecolor="0.6", label=REGIMES[c])
                          for c in present]
    for curve in curves:
        ax.plot(curve.omega0, curve.v, color="#1f3b73", lw=1.2)
    handles.append(Line2D([], [], color="#1f3b73", lw=1.2, label="linear D-subdivision"))
    stable = _field(table, grid, "linear_stable") > 0.5
    decays = codes == DECAYS
    known = np.isfinite(codes)
    vv, ww = np.meshgrid(grid.v.values, grid.omega0.values, indexing="ij")
    sub = known & stable & ~decays
    slow = known & ~stable & decays
    if sub.any():
        ax.plot(ww[sub], vv[sub], ls="", marker="x", color="black", ms=5)
        handles.append(Line2D([], [], ls="", marker="x", color="black",
                              label="oscillates, linearly stable (subcritical / coexisting)"))
    if slow.any():
        ax.plot(ww[slow], vv[slow], ls="", marker="+", color="#444444", ms=6)
        handles.append(Line2D([], [], ls="", marker="+", color="#444444",
                              label="decays, linearly unstable (slow growth)"))
    if "coexisting" in table.column_names:
        _mark_second_start(ax, table, grid, handles, settings)
    overlay_seed_points(ax, window, handles)
    ax.set_xlim(*window[0])
    ax.set_ylim(*window[1])
    ax.set_xlabel(r"$\omega_0$  (dimensionless rotary speed)")
    ax.set_ylabel(r"$v = v_0/\omega_0$  (dimensionless feed)")
    blades = settings["model"]["blade_angles_deg"]
    blade_text = (f"{len(blades)} uniform blades" if len(set(blades)) == 1
                  else "blades " + ",".join(f"{b:g}" for b in blades) + " deg")
    ax.set_title(f"Regimes after the transient: {blade_text}, T = {settings['duration']:g}, "
                 f"dt = {settings['dt']:g}, {table.num_rows}/{grid.size} points", fontsize=10)
    ax.legend(handles=handles, loc="upper center", bbox_to_anchor=(0.5, -0.09), ncol=3,
              fontsize=8, frameon=False)

    for k, (name, label, cm) in enumerate(SEVERITY):
        sax = fig.add_subplot(gs[k // 2, 2 + k % 2])
        mesh = sax.pcolormesh(w_edges, v_edges, np.ma.masked_invalid(_field(table, grid, name)),
                              cmap=cm, shading="flat")
        for curve in curves:
            sax.plot(curve.omega0, curve.v, color="white", lw=0.8, alpha=0.8)
        sax.set_xlim(*window[0])
        sax.set_ylim(*window[1])
        sax.set_title(label, fontsize=9)
        sax.tick_params(labelsize=7)
        fig.colorbar(mesh, ax=sax, fraction=0.046, pad=0.03).ax.tick_params(labelsize=7)
    fig.tight_layout()
    try:
        fig.savefig(path)
    except OSError as err:
        raise StoreError(f"{path}: cannot write the figure ({err.strerror or err})") from err
    finally:
        plt.close(fig)
