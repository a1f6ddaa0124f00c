"""The live view's content without a browser: the TOB chart's layout, the event log's rows
(temporal, on the plots' timeline, never static), step markers, the borehole clearance, and
the replay feeding events in time order with the data (tests/test_view_browser.py looks at
the picture)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml

from rig.view.charts import BOX_H, BOX_W, StackCurve, circle, nice_ticks, tob_chart
from rig.view.layout import CLEARANCE_ENTITY, EVENTS_ENTITY, event_text, orbit_clearance_mm
from rig.view.liveview import LiveView
from rig.view.replay import replay_to_view

ROOT = Path(__file__).resolve().parents[1]
SAMPLE = ROOT / "recordings" / "sample" / "tob-sample.mcap"


def test_nice_ticks() -> None:
    assert nice_ticks(0.0, 21.0) == [0.0, 5.0, 10.0, 15.0, 20.0]
    assert nice_ticks(37.0, 57.0) == [35.0, 40.0, 45.0, 50.0, 55.0]
    assert nice_ticks(0.0, 0.0) == [0.0, 0.2, 0.4, 0.6, 0.8, 1.0]


def test_tob_chart_one_curve_per_stack_inside_the_box() -> None:
    curves = {
        0: StackCurve([(40.0, 6.5), (54.0, 6.4)], wob_N=850.0, n_disks=0),
        1: StackCurve([(54.0, 20.0), (40.0, 19.1)], wob_N=1520.0, n_disks=4),
    }
    chart = tob_chart(curves)
    assert set(chart.curves) == {0, 1}
    for pts in chart.curves.values():
        assert pts.shape == (2, 2)
        assert np.all((pts[:, 0] > 0) & (pts[:, 0] < BOX_W))
        assert np.all((pts[:, 1] > 0) & (pts[:, 1] < BOX_H))
        assert pts[0, 0] < pts[1, 0]  # sorted by speed
    assert chart.curves[1][:, 1].max() < chart.curves[0][:, 1].min()  # more TOB is higher up
    assert [text for *_, text in chart.legend] == ["0 disks, WOB 0.85 kN", "4 disks, WOB 1.52 kN"]
    assert "20" in chart.tick_labels and "40" in chart.tick_labels
    ring = circle(0.8)
    assert np.allclose(ring[0], ring[-1]) and np.allclose(np.hypot(*ring.T), 0.8)


def test_event_rows_say_what_matters() -> None:
    row = event_text("step_done", {"step_id": "s1", "tob_mean_Nm": 6.4597, "settled": True,
                                   "tripped": False, "stick_slip": True, "extra": 1})
    assert row == "step_done step_id=s1 tob_mean_Nm=6.46 stick_slip=True"
    assert "WOB_kN=1.52" in event_text("stack_changed", {"stack_index": 1, "wob_nominal_N": 1520.0})


def test_the_clearance_is_the_simulated_plants() -> None:
    rig = yaml.safe_load((ROOT / "config" / "rig.yaml").read_text())
    sim = yaml.safe_load((ROOT / "config" / "sim.yaml").read_text())
    assert orbit_clearance_mm(rig) == pytest.approx(sim["lateral"]["clearance_m"] * 1e3)
    assert orbit_clearance_mm({}) is None
    assert orbit_clearance_mm({"borehole": {"clearance_m": -1}}) is None


class _Logged:
    def __init__(self, view: LiveView) -> None:
        self.calls: list[tuple[str, str, bool]] = []
        real = view._rec.log

        def log(entity: str, archetype: Any, *, static: bool = False, **kw: Any) -> None:
            self.calls.append((entity, type(archetype).__name__, static))
            real(entity, archetype, static=static, **kw)

        view._rec.log = log  # type: ignore[method-assign]


def test_events_are_temporal_and_steps_are_marked(tmp_path: Path) -> None:
    view = LiveView("marks", sink="rrd", rrd_path=tmp_path / "m.rrd", clearance_mm=0.8)
    logged = _Logged(view)
    view.set_clearance(0.9)
    view.columns("load/tob", [0.0, 1.0, 2.0], [0.0, 5.0, 10.0])
    view.event("step_started", 1.5, step_id="s1", speed_cmd_rpm=40.0)
    view.event("checkpoint", 1.6, label="step")
    view.step_result({"stack_index": 0, "n_disks": 0, "wob_nominal_N": 850.0,
                      "bottom_speed_mean_rpm": 40.0, "tob_mean_Nm": 6.5, "window_end_s": 2.0})
    view.close()
    assert view.warning is None
    events = [c for c in logged.calls if c[0] == EVENTS_ENTITY]
    assert len(events) == 3 and not any(static for *_, static in events)
    assert ("load/tob/step_start", "Scalars", False) in logged.calls
    assert (CLEARANCE_ENTITY, "LineStrips2D", True) in logged.calls
    assert any(e.startswith("tob_vs_speed/stack_0") for e, *_ in logged.calls)
    assert (tmp_path / "m.rrd").stat().st_size > 0


class _FakeView:
    """Records what a replay sends, in order."""

    rop_interval_s = 0.05

    def __init__(self) -> None:
        self.sent_up_to = -np.inf
        self.late: list[tuple[str, float, float]] = []
        self.kinds: list[str] = []
        self.points: dict[str, int] = {}
        self.clearance: float | None = None

    def columns(self, entity: str, t: Any, values: Any) -> None:
        self.sent_up_to = max(self.sent_up_to, float(np.max(t)))
        self.points[entity] = self.points.get(entity, 0) + len(t)

    def orbit(self, t: Any, x: Any, y: Any) -> None:
        self.columns("orbit", t, x)

    def event(self, kind: str, t_s: float | None = None, **fields: Any) -> None:
        self.kinds.append(kind)
        if t_s is not None and t_s > self.sent_up_to + 0.15:
            self.late.append((kind, t_s, self.sent_up_to))

    def step_result(self, result: dict[str, Any]) -> None:
        self.kinds.append("result")

    def set_clearance(self, mm: float | None) -> None:
        self.clearance = mm

    def send(self) -> None:
        pass


def test_a_paced_replay_sends_events_with_the_data() -> None:
    view = _FakeView()
    report = replay_to_view(SAMPLE, view, speed=1000.0)
    assert report.events == 24 and report.steps == 4
    assert view.kinds[0] == "run_started" and view.kinds[-1] == "run_ended"
    assert view.kinds.count("result") == 4
    assert not view.late, view.late  # each event after the data up to its time
    assert view.points["spindle/rop"] > 100  # ROP over 0.1-s slices (one estimator)


@pytest.mark.parametrize("how", ["SIGTERM", "SIGKILL"])
def test_the_served_viewer_ends_with_its_command(how: str) -> None:
    """``rig replay --serve``: 127.0.0.1 only; after SIGTERM (the command cleans up) or
    SIGKILL (the kernel's parent-death signal stops the server) both ports are closed."""
    import signal
    import time

    from tests.browser_support import ServedCommand, listening_addresses, port_open

    served = ServedCommand(["replay", str(SAMPLE), "--speed", "50"])
    ports = (served.grpc_port, served.web_port)
    try:
        served.wait_for("replay done", 120)
        assert listening_addresses(*ports) == {f"127.0.0.1:{p}" for p in ports}
        if how == "SIGKILL":
            served.proc.send_signal(signal.SIGKILL)
            served.proc.wait(10)
    finally:
        code = served.terminate()
    assert code == (-9 if how == "SIGKILL" else 0), served.output()
    deadline = time.monotonic() + 15
    while any(port_open(p) for p in ports) and time.monotonic() < deadline:
        time.sleep(0.2)
    assert not [p for p in ports if port_open(p)], "the served viewer outlived its command"


def test_the_decimating_callback_buffers_what_sample_buffers(tmp_path: Path) -> None:
    """The live callback's early drop (most samples of a 1 kHz device) keeps exactly the
    points :meth:`LiveView.sample` keeps, for every device."""
    import math as _math
    import random

    from drivers import DynamometerSample, EddyProbeSample, EncoderSample, LvdtSample

    rng = random.Random(2)
    streams = {
        "dynamometer": [DynamometerSample(k * 1e-3, k * 1e-3, k & 255, 1.0, 2.0,
                                          rng.uniform(0, 2e3), rng.uniform(-9, 9), False, 0)
                        for k in range(3000)],
        "top_encoder": [EncoderSample(k * 2e-3 + (3e-3 if k > 700 else 0.0), 0.0, k & 255,
                                      0.1 * k, rng.uniform(0, 5), 0) for k in range(1500)],
        "eddy_probes": [EddyProbeSample(k * 2e-3, 0.0, k & 255, 1e-4 * k, 2e-4, 1.0, 2.0, 0)
                        for k in range(1500)],
        "lvdt": [LvdtSample(k * 1e-2, k * 1e-2, k & 255, 0.1 + 1e-6 * k, 1.0, 0)
                 for k in range(300)],
    }
    mix = random.Random(5)  # views[2]: the sizes of the parts, single samples or batches
    singles = batches = 0
    layouts: dict[Any, dict[str, tuple[str, int]]] = {}
    views = [LiveView(f"v{i}", sink="rrd", rrd_path=tmp_path / f"v{i}.rrd",
                      send_interval_s=1e9) for i in range(3)]
    import dataclasses

    import numpy as np

    from drivers import SampleBatch

    for device, samples in streams.items():
        show = views[0].sample_callback(device)
        for s in samples:
            show(s)
            views[1].sample(device, s)
        # views[2]: as the columnar path delivers them, batches of 1 to 12 samples and single
        # samples mixed, through the one decimation of watch()
        one, many = views[2]._callbacks(device)
        k = 0
        while k < len(samples):
            size = mix.randint(1, 12)
            part = samples[k:k + size]
            if mix.random() < 0.3:
                singles += 1
                for s in part:
                    one(s)
            else:
                batches += 1
                kind = type(part[0])
                columns = {f.name: np.array([getattr(s, f.name) for s in part])
                           for f in dataclasses.fields(kind)}
                if mix.random() < 0.5:
                    many(SampleBatch(kind, columns))
                else:  # as the compiled chunk decoder's: rows of a float and an int matrix
                    names = list(columns)
                    is_float = [columns[n].dtype.kind == "f" for n in names]
                    floats = np.array([columns[n] for n, f in zip(names, is_float) if f])
                    ints = np.array([columns[n] for n, f in zip(names, is_float) if not f],
                                    dtype=np.int64).reshape(-1, len(part))
                    layout, fi, ii = {}, 0, 0
                    for n, f in zip(names, is_float):
                        if f:
                            layout[n], fi = ("f", fi), fi + 1
                        else:
                            kind_i = "b" if columns[n].dtype.kind == "b" else "i"
                            layout[n], ii = (kind_i, ii), ii + 1
                    # one layout object per kind, as the decoder's (its joined fast path)
                    layout = layouts.setdefault(kind, layout)
                    many(SampleBatch.from_rows(kind, floats, ints, layout))
            k += size
    # batches and single samples were mixed; the batches since the last single sample are
    # still queued (decimated when the view next sends or takes a single sample): now
    assert singles > 20 and batches > 50
    views[2]._take_queued()
    assert not views[2]._queued
    for entity, series in views[1]._series.items():
        assert series.times == views[2]._series[entity].times, entity
        assert series.values == views[2]._series[entity].values, entity
    assert views[1]._orbit.times == views[2]._orbit.times and len(views[1]._orbit.times) > 100
    assert views[1]._orbit.values == views[2]._orbit.values
    assert views[1]._orbit_y == views[2]._orbit_y
    assert views[1]._last_t == views[2]._last_t
    direct, gated = views[1], views[0]
    assert direct._series.keys() == gated._series.keys() and len(direct._series) >= 5
    for entity, series in direct._series.items():
        assert series.times == gated._series[entity].times, entity
        assert series.values == gated._series[entity].values, entity
        assert 0 < len(series.times) < 3000
    assert direct._orbit.times == gated._orbit.times and direct._orbit_y == gated._orbit_y
    assert _math.isclose(direct._last_t, gated._last_t)
    for view in views:
        view.close()


def test_the_bulk_decimation_keeps_the_points_the_per_sample_rule_keeps() -> None:
    """``_kept`` (bisection jumps over a batch's times) against the per-sample rule (keep
    ``t`` when ``t >= next_t``, then ``next_t = t + min_dt``) on random times in order, with
    ties, steps much finer and much coarser than ``min_dt``, epoch-sized times, and ``next_t``
    before, inside and after the batch."""
    import math

    from hypothesis import given, settings
    from hypothesis import strategies as st

    from rig.view.liveview import _finite_in_order, _kept

    @settings(max_examples=300, deadline=None)
    @given(st.lists(st.sampled_from([0.0, 1e-4, 1e-3, 2e-3, 4.999e-3, 5e-3, 0.2]), max_size=80),
           st.sampled_from([0.0, 1.7e9]), st.sampled_from([0.0, 1e-9, 5e-3, 0.05]),
           st.one_of(st.just(-math.inf), st.floats(-0.01, 0.5)))
    def check(steps: list[float], origin: float, min_dt: float, due: float) -> None:
        times = origin + np.cumsum(np.array(steps, dtype=np.float64))
        assert _finite_in_order(times)
        next_t = due if due == -math.inf else origin + due
        want, t_next = [], next_t
        for i, t in enumerate(times.tolist()):
            if t >= t_next:
                t_next = t + min_dt
                want.append(i)
        assert _kept(times, next_t, min_dt).tolist() == want

    check()
    assert not _finite_in_order(np.array([0.0, 2.0, 1.0]))
    assert not _finite_in_order(np.array([0.0, math.nan]))
