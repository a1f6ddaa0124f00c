"""Geometry of the live view's drawn charts, free of rerun (so it is tested on its own).

rerun's 2-D views have equal axes, no axis ticks and y pointing down. Two panels need more:

- the TOB-vs-bottom-speed chart: rpm against N m in one plot box of fixed size, so each axis
  is scaled to the box, with its own axes, ticks, tick labels and a legend (:func:`tob_chart`);
- the BHA orbit: millimetres on both axes (equal, as they should be), y up, and the borehole
  clearance as a circle (:func:`circle`), and the whirl: the orbit less its running mean
  (:func:`whirl_um`).

Everything here returns plain numpy arrays and strings; :mod:`rig.view.liveview` logs them.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

#: the TOB chart's plot box, in scene units (x right, y down in rerun)
BOX_W = 100.0
BOX_H = 62.0
TICK = 1.5
#: the legend's rows (scene units) and the width of a label's character at the usual zoom
LEGEND_ROW = 8.0
CHAR_W = 2.3
#: rerun draws a point's label below the point: anchors are raised by about half a label
LABEL_DROP = 3.5
#: what the chart's view frames (room for the tick labels, titles and legend)
CHART_X_RANGE = (-12.0, BOX_W + 62.0)
CHART_Y_RANGE = (-10.0, BOX_H + 14.0)


def circle(radius: float, n: int = 181, centre: tuple[float, float] = (0.0, 0.0)) -> np.ndarray:
    """A closed polyline of ``n`` points (first == last) around ``centre``."""
    a = np.linspace(0.0, 2.0 * math.pi, n)
    return np.column_stack([centre[0] + radius * np.cos(a), centre[1] + radius * np.sin(a)])


def nice_ticks(lo: float, hi: float, target: int = 5) -> list[float]:
    """About ``target`` round tick values covering [lo, hi] (steps of 1, 2, 2.5 or 5 x 10^k)."""
    if not (math.isfinite(lo) and math.isfinite(hi)):
        return []
    if hi <= lo:
        hi = lo + 1.0
    raw = (hi - lo) / max(1, target)
    mag = 10.0 ** math.floor(math.log10(raw))
    step = next(m * mag for m in (1.0, 2.0, 2.5, 5.0, 10.0) if m * mag >= raw)
    first = math.floor(lo / step + 1e-9) * step
    ticks = []
    k = 0
    while first + k * step <= hi + step * 1e-9:
        ticks.append(round(first + k * step, 10))
        k += 1
    return ticks


def _fmt(value: float) -> str:
    return f"{value:.0f}" if abs(value - round(value)) < 1e-9 else f"{value:g}"


@dataclass
class StackCurve:
    """One disk stack's finished steps: (bottom speed rpm, TOB N m) and its WOB (N)."""

    points: list[tuple[float, float]] = field(default_factory=list)
    wob_N: float | None = None
    n_disks: int | None = None

    def label(self, stack: object) -> str:
        text = f"{self.n_disks} disks" if self.n_disks is not None else f"stack {stack}"
        if self.wob_N is not None and math.isfinite(self.wob_N):
            text += f", WOB {self.wob_N / 1e3:.2f} kN"
        return text


@dataclass
class TobChart:
    """What to draw: every array is an (n, 2) array of scene positions."""

    axes: list[np.ndarray]  # the box's left and bottom edges and the ticks
    grid: list[np.ndarray]  # light lines at the ticks inside the box
    tick_positions: np.ndarray
    tick_labels: list[str]
    titles: list[tuple[tuple[float, float], str]]
    curves: dict[object, np.ndarray]
    legend: list[tuple[object, np.ndarray, tuple[float, float], str]]  # stack, line, anchor, text


def tob_chart(curves: Mapping[object, StackCurve]) -> TobChart:
    """Lay out the TOB-vs-bottom-speed chart of all stacks so far (one curve per stack).

    The x axis spans the speeds with a margin, the y axis 0 (or the lowest TOB) to the
    highest TOB plus 10 %; both are mapped onto the BOX_W x BOX_H box.
    """
    speeds = [s for c in curves.values() for s, _ in c.points]
    tobs = [t for c in curves.values() for _, t in c.points]
    if speeds:
        x_lo, x_hi = min(speeds), max(speeds)
        pad = max(0.08 * (x_hi - x_lo), 1.0)
        x_lo, x_hi = max(0.0, x_lo - pad), x_hi + pad
        y_lo, y_hi = min(0.0, min(tobs)), max(tobs) * 1.1 if max(tobs) > 0 else 1.0
    else:
        x_lo, x_hi, y_lo, y_hi = 0.0, 100.0, 0.0, 10.0
    x_ticks = [v for v in nice_ticks(x_lo, x_hi) if x_lo - 1e-9 <= v <= x_hi + 1e-9]
    y_ticks = [v for v in nice_ticks(y_lo, y_hi) if y_lo - 1e-9 <= v <= y_hi + 1e-9]

    def to_scene(speed: Sequence[float], tob: Sequence[float]) -> np.ndarray:
        x = (np.asarray(speed, dtype=float) - x_lo) / (x_hi - x_lo) * BOX_W
        y = BOX_H - (np.asarray(tob, dtype=float) - y_lo) / (y_hi - y_lo) * BOX_H
        return np.column_stack([x, y])

    axes = [np.array([[0.0, 0.0], [0.0, BOX_H], [BOX_W, BOX_H]])]
    grid: list[np.ndarray] = []
    positions: list[tuple[float, float]] = []
    labels: list[str] = []
    for v in x_ticks:
        x = float(to_scene([v], [y_lo])[0, 0])
        axes.append(np.array([[x, BOX_H], [x, BOX_H + TICK]]))
        grid.append(np.array([[x, 0.0], [x, BOX_H]]))
        positions.append((x, BOX_H + 0.5 * TICK))
        labels.append(_fmt(v))
    for v in y_ticks:
        y = float(to_scene([x_lo], [v])[0, 1])
        axes.append(np.array([[-TICK, y], [0.0, y]]))
        grid.append(np.array([[0.0, y], [BOX_W, y]]))
        positions.append((-3.0 * TICK, y - LABEL_DROP))
        labels.append(_fmt(v))
    titles = [
        ((BOX_W / 2, BOX_H + 4.5 * TICK), "bottom speed (rpm)"),
        ((12.0, -4.0 * TICK - LABEL_DROP), "TOB (N m)"),
    ]
    mapped: dict[object, np.ndarray] = {}
    legend = []
    for i, (stack, curve) in enumerate(curves.items()):
        pts = sorted(curve.points)
        mapped[stack] = to_scene([s for s, _ in pts], [t for _, t in pts])
        y = 3.0 + LEGEND_ROW * i
        line = np.array([[BOX_W + 4.0, y], [BOX_W + 10.0, y]])
        text = curve.label(stack)
        # rerun centres a point's label on it: shift it so that the text starts at the line
        anchor = (BOX_W + 11.0 + CHAR_W * len(text) / 2.0, y - LABEL_DROP)
        legend.append((stack, line, anchor, text))
    return TobChart(
        axes=axes,
        grid=grid,
        tick_positions=np.array(positions, dtype=float).reshape(-1, 2),
        tick_labels=labels,
        titles=titles,
        curves=mapped,
        legend=legend,
    )


def whirl_um(
    tail: tuple[np.ndarray, np.ndarray], t: np.ndarray, xy: np.ndarray, window_s: float
) -> tuple[np.ndarray, tuple[np.ndarray, np.ndarray]]:
    """The orbit points ``xy`` (mm, at times ``t``) less their running mean over the last
    ``window_s`` (the points of ``tail`` before them included), in um; and the new tail
    (the points of the last ``window_s``) for the next call."""
    tail_t, tail_xy = tail
    all_t = np.concatenate([tail_t, t])
    all_xy = np.concatenate([tail_xy, xy])
    sums = np.vstack([np.zeros((1, 2)), np.cumsum(all_xy, axis=0)])
    start = np.searchsorted(all_t, all_t - window_s, side="left")
    end = np.arange(1, len(all_t) + 1)
    mean = (sums[end] - sums[start]) / (end - start)[:, None]
    new = slice(len(tail_t), None)
    um = (all_xy[new] - mean[new]) * 1e3
    keep = all_t >= all_t[-1] - window_s
    return um, (all_t[keep], all_xy[keep])
