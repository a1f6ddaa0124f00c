"""Settle detection, revolution-window averaging and the results tables, on known signals."""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import numpy as np
import pytest

from rig.config.plan import SettleCriteria, Tolerance
from rig.plans.steady import (
    angle_at,
    check_settled,
    fitted_slope,
    revolution_crossing,
    revolution_target,
    stick_fraction,
    window_stats,
)
from rig.run.results import (
    RESULT_COLUMNS,
    StepResult,
    plot_tob_curves,
    read_results_json,
    tob_curves,
    write_results_csv,
    write_results_json,
)

CRITERIA = SettleCriteria(
    window_s=1.0,
    check_every_s=0.25,
    min_s=1.0,
    max_s=20.0,
    tob=Tolerance(0.5, 0.02, 0.5),
    bottom_speed=Tolerance(0.05, 0.02, 0.1),
)


def test_fitted_slope_matches_a_line() -> None:
    t = np.linspace(0.0, 3.0, 301)
    assert fitted_slope(t, 2.5 * t - 1.0) == pytest.approx(2.5)
    assert fitted_slope([1.0], [3.0]) == 0.0
    assert fitted_slope([1.0, 1.0], [3.0, 4.0]) == 0.0


def test_window_stats_is_half_open() -> None:
    t = np.arange(10) * 0.1
    y = np.arange(10.0)
    s = window_stats(t, y, 0.2, 0.5)  # samples 2, 3, 4
    assert s.n == 3 and s.mean == pytest.approx(3.0) and s.std == pytest.approx(np.std([2, 3, 4]))
    assert math.isnan(window_stats(t, y, 5.0, 6.0).mean)


def _exp_settling(tau: float, t_end: float, rate: float = 1000.0):
    t = np.arange(0.0, t_end, 1.0 / rate)
    tob = 40.0 + 20.0 * np.exp(-t / tau)
    rpm = 10.0 * (1.0 - np.exp(-t / tau))
    return t, tob, rpm


def test_settled_only_after_the_transient_decays() -> None:
    t, tob, rpm = _exp_settling(tau=1.0, t_end=12.0)
    first = None
    for now in np.arange(2.0, 12.0, 0.25):
        if check_settled(CRITERIA, now, t, tob, t, rpm).settled:
            first = now
            break
    assert first is not None
    # closed form: slope of the TOB transient 20/tau exp(-t/tau) <= 0.5 N m/s and the speed's
    # 10 exp(-t/tau) <= 0.1 rpm/s => t >= ln(100) = 4.6 s (on the window centre, +0.5 s)
    assert 4.6 <= first <= 6.0
    # a signal that keeps drifting never settles
    drift = 40.0 + 1.0 * t
    assert not check_settled(CRITERIA, 11.0, t, drift, t, rpm).settled
    # not enough samples: not settled
    assert not check_settled(CRITERIA, 0.5, t, tob, t, rpm).settled


def test_noise_within_tolerance_settles() -> None:
    rng = np.random.default_rng(1)
    t = np.arange(0.0, 5.0, 1e-3)
    tob = 30.0 + rng.normal(0.0, 2.0, t.size)
    rpm = 5.0 + rng.normal(0.0, 0.05, t.size)
    assert check_settled(CRITERIA, 4.0, t, tob, t, rpm).settled


def test_revolution_target_and_crossing() -> None:
    # at least N turns and at least min_s: turns in min_s rounded up, never below N
    assert revolution_target(0.2, 1) == 1  # slow: one turn takes longer than min_s
    assert revolution_target(1.2, 1) == 2  # fast: 1.2 turns in min_s -> 2 whole turns
    assert revolution_target(3.0, 1) == 3
    assert revolution_target(0.5, 2) == 2
    # 12 rpm -> 5 s per turn; 2 turns from angle0 at t = 1 + 10 s
    t = np.arange(0.0, 20.0, 0.002)
    angle = 0.3 + 2 * math.pi * 0.2 * t
    assert angle_at(t, angle, 1.0) == pytest.approx(0.3 + 2 * math.pi * 0.2)
    assert angle_at(t, angle, 25.0) is None
    t_end = revolution_crossing(t, angle, 0.3 + 2 * math.pi * 0.2 * 1.0, 2)
    assert t_end == pytest.approx(11.0, abs=0.0021)
    assert revolution_crossing(t, angle, 0.3, 10) is None


def test_stick_fraction() -> None:
    top = np.full(100, 10.0)
    bot = np.concatenate([np.zeros(25), np.full(75, 10.0)])
    assert stick_fraction(top, bot, 0.1) == pytest.approx(0.25)
    assert stick_fraction(np.zeros(5), np.zeros(5), 0.1) == 0.0


def _result(stack: int, speed: float, tob: float, **kw) -> StepResult:
    base: dict = dict(
        session="s1", stack_index=stack, n_disks=stack, wob_nominal_N=850.0 + 167.5 * stack,
        wob_mean_N=850.0 + 167.5 * stack, wob_std_N=5.0, speed_cmd_rpm=speed,
        top_speed_mean_rpm=speed, bottom_speed_mean_rpm=speed, tob_mean_Nm=tob, tob_std_Nm=1.0,
        revolutions=1.0, rop_m_per_h=0.01, settled=True, settle_time_s=2.0, window_start_s=0.0,
        window_end_s=1.0, tripped=False, stick_slip=False,
    )
    base.update(kw)
    return StepResult(**base)


def test_results_tables_round_trip(tmp_path: Path) -> None:
    results = [
        _result(0, 1.0, 10.0),
        _result(0, 5.0, 9.0, direction="up"),
        _result(1, 5.0, 20.0, tripped=True, tob_std_Nm=math.nan),
    ]
    csv_path = write_results_csv(tmp_path / "r.csv", results)
    rows = list(csv.DictReader(csv_path.open()))
    assert tuple(rows[0].keys()) == RESULT_COLUMNS
    assert [float(r["tob_mean_Nm"]) for r in rows] == [10.0, 9.0, 20.0]
    assert rows[2]["tripped"] == "True" and rows[2]["tob_std_Nm"] == ""
    json_path = write_results_json(tmp_path / "r.json", results, {"session": "s1"})
    doc = json.loads(json_path.read_text())  # strict JSON: NaN became null
    assert doc["session"] == "s1" and doc["steps"][2]["tob_std_Nm"] is None
    header, back = read_results_json(json_path)
    assert header == {"session": "s1"} and back[0] == results[0]
    contract = [
        "session", "stack_index", "n_disks", "wob_nominal_N", "wob_mean_N", "wob_std_N",
        "speed_cmd_rpm", "top_speed_mean_rpm", "bottom_speed_mean_rpm", "tob_mean_Nm",
        "tob_std_Nm", "revolutions", "rop_m_per_h", "settled", "settle_time_s", "window_start_s",
        "window_end_s", "tripped", "stick_slip",
    ]
    assert list(RESULT_COLUMNS[: len(contract)]) == contract


def test_curves_and_plot(tmp_path: Path) -> None:
    results = [_result(s, v, 10.0 + s + 0.1 * v) for s in (1, 0) for v in (5.0, 1.0, 3.0)]
    results.append(_result(0, 8.0, 99.0, tripped=True))
    curves = tob_curves(results)
    assert [c.wob_nominal_N for c in curves] == [850.0, 1017.5]
    assert curves[0].speed_rpm == [1.0, 3.0, 5.0]  # sorted, tripped step left out
    png = plot_tob_curves(tmp_path / "tob.png", results)
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 10_000
