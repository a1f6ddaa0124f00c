"""Small pure helpers shared by every layer of ``rig`` (it imports nothing of ours).

- :func:`json_safe`: the one NaN/None rule for JSON (non-finite floats become ``None``, numpy
  scalars and arrays become Python values, enums their value).
- :func:`fitted_slope`: the least-squares slope used wherever a trend is measured.
- :func:`rop_m_per_h`, :class:`TrailingRop` and :func:`trailing_rop_m_per_h`: the one rate-of-penetration estimator
  (least-squares slope of the spindle position over a window, in m/h). The runner's per-step
  ROP, the analysis, the live view and the replay all use it, so they show the same curve.
"""

from __future__ import annotations

import enum
import math
from collections import deque
from collections.abc import Mapping
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

#: bus times from this on (2001) are epoch seconds (a real bus), below it simulated seconds
#: (an accelerated session, from 0): export --time absolute and the live view's timeline
EPOCH_THRESHOLD_S = 1e9
#: the trailing window of the ROP curve shown in the live view and the replay, s
ROP_WINDOW_S = 1.0
#: a trailing ROP value needs samples spanning more than this fraction of the window
ROP_MIN_SPAN_FRACTION = 0.5
#: a new point of the ROP curve at most this often, s
ROP_INTERVAL_S = 0.05


def finite_or_none(value: Any) -> float | None:
    """``float(value)`` when it is a finite number, else ``None``."""
    try:
        f = float(value)
    except (TypeError, ValueError):
        return None
    return f if math.isfinite(f) else None


def json_safe(value: Any) -> Any:
    """A JSON-safe copy of ``value``: non-finite floats become ``None``, numpy scalars and
    arrays Python values, enums their value, mappings dicts with string keys, sequences lists;
    anything else its ``str``."""
    if type(value) is float:  # the common case first (the recorder encodes every sample)
        return value if math.isfinite(value) else None
    if value is None or type(value) in (bool, str, int):
        return value
    if isinstance(value, enum.Enum):
        return json_safe(value.value)
    if isinstance(value, (bool, str)):
        return value
    if isinstance(value, (float, np.floating)):
        f = float(value)
        return f if math.isfinite(f) else None
    if isinstance(value, (int, np.integer)):
        return int(value)
    if isinstance(value, np.bool_):
        return bool(value)
    if isinstance(value, Mapping):
        return {str(k): json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [json_safe(v) for v in value]
    if hasattr(value, "tolist"):
        return json_safe(value.tolist())
    return str(value)


def fitted_slope(t: ArrayLike, y: ArrayLike) -> float:
    """Least-squares slope dy/dt (0 for fewer than two samples or no time spread)."""
    ta = np.asarray(t, dtype=float)
    ya = np.asarray(y, dtype=float)
    if ta.size < 2:
        return 0.0
    tc = ta - ta.mean()
    denom = float(np.dot(tc, tc))
    if denom <= 0.0:
        return 0.0
    return float(np.dot(tc, ya - ya.mean()) / denom)


def rop_m_per_h(t_s: ArrayLike, position_m: ArrayLike) -> float:
    """Rate of penetration over the samples given: least-squares slope of the spindle
    position, m/h (NaN for fewer than two samples or no time spread)."""
    ta = np.asarray(t_s, dtype=float)
    if ta.size < 2 or not float(ta.max() - ta.min()) > 0.0:
        return math.nan
    return fitted_slope(ta, position_m) * 3600.0


class TrailingRop:
    """The ROP curve, one sample at a time: :meth:`add` returns the :func:`rop_m_per_h` of the
    samples in ``[t - window_s, t]`` when it is due (at most every ``interval_s``) and those
    samples span more than ``ROP_MIN_SPAN_FRACTION * window_s``, else ``None``. The live view
    feeds it sample by sample; :func:`trailing_rop_m_per_h` feeds it a whole array, so both
    give the same points."""

    __slots__ = ("_next_t", "_t", "_x", "interval_s", "window_s")

    def __init__(self, window_s: float = ROP_WINDOW_S, interval_s: float = ROP_INTERVAL_S) -> None:
        self.window_s = float(window_s)
        self.interval_s = float(interval_s)
        self._t: deque[float] = deque()
        self._x: deque[float] = deque()
        self._next_t = -math.inf

    def add(self, t_s: float, position_m: float) -> float | None:
        ts, xs = self._t, self._x
        ts.append(t_s)
        xs.append(position_m)
        while ts and ts[0] < t_s - self.window_s:
            ts.popleft()
            xs.popleft()
        if t_s < self._next_t or len(ts) < 2 or not ts[-1] - ts[0] > (
                ROP_MIN_SPAN_FRACTION * self.window_s):
            return None
        self._next_t = t_s + self.interval_s
        return rop_m_per_h(np.fromiter(ts, float, len(ts)), np.fromiter(xs, float, len(xs)))


def trailing_rop_m_per_h(t_s: ArrayLike, position_m: ArrayLike, window_s: float = ROP_WINDOW_S,
                         interval_s: float = 0.05) -> tuple[np.ndarray, np.ndarray]:
    """The ROP curve of a whole record (see :class:`TrailingRop`): ``(times, rop_m_per_h)``."""
    est = TrailingRop(window_s, interval_s)
    out_t: list[float] = []
    out_v: list[float] = []
    for t, x in zip(np.asarray(t_s, dtype=float).tolist(),
                    np.asarray(position_m, dtype=float).tolist()):
        v = est.add(t, x)
        if v is not None:
            out_t.append(t)
            out_v.append(v)
    return np.asarray(out_t, dtype=float), np.asarray(out_v, dtype=float)
