"""The shared helpers of rig.values: the one NaN/None rule and the one ROP estimator, checked
against closed forms, and the live view and the replay shown to draw the same ROP curve."""

from __future__ import annotations

import enum
import json
import math
from types import SimpleNamespace

import numpy as np
import pytest

from rig.values import (
    ROP_WINDOW_S,
    TrailingRop,
    finite_or_none,
    json_safe,
    rop_m_per_h,
    trailing_rop_m_per_h,
)


class _Colour(enum.IntEnum):
    RED = 3


def test_json_safe_turns_every_non_finite_into_null_and_numpy_into_python():
    value = {"a": math.nan, "b": [np.float32(1.5), np.inf, -math.inf], 3: np.int64(7),
             "c": np.array([1.0, np.nan]), "d": _Colour.RED, "e": np.bool_(True), "f": None}
    out = json_safe(value)
    assert out == {"a": None, "b": [1.5, None, None], "3": 7, "c": [1.0, None], "d": 3,
                   "e": True, "f": None}
    json.dumps(out, allow_nan=False)  # strict JSON
    assert type(out["3"]) is int and type(out["e"]) is bool


@pytest.mark.parametrize("value, expected", [(1, 1.0), (np.float64(2.5), 2.5), (math.nan, None),
                                             (math.inf, None), ("x", None), (None, None)])
def test_finite_or_none(value, expected):
    assert finite_or_none(value) == expected


def test_rop_of_a_constant_feed_is_the_feed_rate_in_m_per_h():
    t = np.linspace(10.0, 12.0, 201)
    rate_m_s = 2.5e-4
    x = 0.1 + rate_m_s * (t - 10.0)
    assert rop_m_per_h(t, x) == pytest.approx(rate_m_s * 3600.0, rel=1e-9)
    # least squares: zero-mean noise symmetric about the line leaves the slope unchanged
    noise = 1e-5 * np.where(np.arange(t.size) % 2 == 0, 1.0, -1.0)
    noise = noise - np.polyval(np.polyfit(t, noise, 1), t)  # remove any trend of the pattern
    assert rop_m_per_h(t, x + noise) == pytest.approx(rate_m_s * 3600.0, rel=1e-9)
    assert math.isnan(rop_m_per_h(t[:1], x[:1]))
    assert math.isnan(rop_m_per_h(np.full(5, 3.0), np.arange(5.0)))


def test_trailing_rop_follows_a_change_of_feed_rate_within_one_window():
    t = np.arange(0.0, 6.0, 0.01)
    x = np.where(t < 3.0, 1e-4 * t, 3e-4 + 4e-4 * (t - 3.0))
    tt, rop = trailing_rop_m_per_h(t, x)
    before = rop[tt < 3.0]
    after = rop[tt >= 3.0 + ROP_WINDOW_S]
    assert before.size and after.size
    np.testing.assert_allclose(before, 1e-4 * 3600.0, rtol=1e-9)
    np.testing.assert_allclose(after, 4e-4 * 3600.0, rtol=1e-9)
    # no point before the window is half full; at most one point per interval
    assert tt[0] > 0.5 * ROP_WINDOW_S - 1e-9
    assert np.all(np.diff(tt) >= 0.05 - 1e-9)


def test_the_live_view_and_the_replay_draw_the_same_rop_curve():
    from rig.view.layout import ROP_ENTITY
    from rig.view.liveview import LiveView
    from rig.view.replay import ReplayReport, _send_channels

    rng = np.random.default_rng(1)
    t = np.arange(0.0, 8.0, 0.01)
    x = 0.05 + 2e-4 * t + 1e-4 * np.sin(3.0 * t) + 2e-6 * rng.standard_normal(t.size)

    live = LiveView("rop-live", sink="none", send_interval_s=1e9)
    live.enabled = True  # no sink: buffer only, never sent
    for ti, xi in zip(t, x):
        live.sample("lvdt", SimpleNamespace(t_s=float(ti), position_m=float(xi)))
    series = live._series[ROP_ENTITY]
    live_t, live_v = np.asarray(series.times), np.asarray(series.values)

    sent: dict[str, tuple[np.ndarray, np.ndarray]] = {}

    class _Capture:
        rop_interval_s = live.rop_interval_s

        def columns(self, entity, times, values):
            sent[entity] = (np.asarray(times), np.asarray(values))

        def orbit(self, *args):
            pass

    empty = np.zeros(0)
    ch = SimpleNamespace(top_t_s=empty, top_speed_rad_s=empty, bottom_t_s=empty,
                         bottom_speed_rad_s=empty, cmd_t_s=empty, cmd_speed_rpm=empty,
                         dyn_t_s=empty, mz_Nm=empty, fz_N=empty, lvdt_t_s=t,
                         lvdt_position_m=x, eddy_t_s=empty, eddy_x_m=empty, eddy_y_m=empty)
    _send_channels(_Capture(), ch, None, ReplayReport())
    replay_t, replay_v = sent[ROP_ENTITY]
    assert live_t.size > 100
    np.testing.assert_array_equal(live_t, replay_t)
    np.testing.assert_allclose(live_v, replay_v, rtol=0, atol=1e-12)


def test_trailing_rop_one_sample_at_a_time_equals_the_batch():
    t = np.cumsum(np.full(300, 0.013))
    x = 1e-3 * np.sqrt(t)
    est = TrailingRop(0.5, 0.1)
    points = [(ti, v) for ti, xi in zip(t, x) if (v := est.add(float(ti), float(xi))) is not None]
    bt, bv = trailing_rop_m_per_h(t, x, 0.5, 0.1)
    assert [p[0] for p in points] == bt.tolist()
    np.testing.assert_allclose([p[1] for p in points], bv, rtol=1e-12)
