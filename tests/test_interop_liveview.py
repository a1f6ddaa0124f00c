"""The live view's timeline and session properties, read back from real .rrd files.

A session on the wall clock (a real bus; here the simulated rig in real time, whose frames the
host receives with epoch timestamps like any python-can bus) is shown on a timestamp timeline
(the viewer then shows the date and time of day, not 57 years of duration); an accelerated
session stays on a duration timeline from 0. The session's properties (rig, protocol, bit,
rock, operator) are a recording property and the first row of the event log.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import pytest

from rig.recording.metadata import session_properties
from rig.view.layout import EVENTS_ENTITY, TIMELINE
from rig.view.liveview import LiveView
from tests.interop_support import SAMPLE


def _chunks(rrd: Path) -> list[Any]:
    from rerun.chunk import RrdReader

    return list(RrdReader(rrd).stream().collect().stream())


def _time_type(chunks: list[Any]) -> set[str]:
    types = set()
    for chunk in chunks:
        batch = chunk.to_record_batch()
        if TIMELINE in batch.schema.names:
            types.add(str(batch.schema.field(TIMELINE).type))
    return types


def _texts(chunks: list[Any], entity: str) -> list[str]:
    out: list[str] = []
    for chunk in chunks:
        if chunk.entity_path != f"/{entity}":
            continue
        batch = chunk.to_record_batch()
        for name in batch.schema.names:
            if name.endswith(":text"):
                out.extend(v for row in batch.column(name).to_pylist() for v in (row or []))
    return out


def _property(chunks: list[Any], name: str) -> dict[str, str]:
    for chunk in chunks:
        if chunk.entity_path == f"/__properties/{name}":
            batch = chunk.to_record_batch()
            return {n: batch.column(n).to_pylist()[0][0] for n in batch.schema.names
                    if not n.startswith("rerun.")}
    return {}


def test_a_wall_clock_session_is_on_a_timestamp_timeline(tmp_path: Path) -> None:
    from rig.recording.writer import record_session
    from rig.session.core import Session

    rrd = tmp_path / "live.rrd"
    before = time.time()
    with Session("sim", realtime=True, seed=1) as session:
        recorder = record_session(session, tmp_path / "s.mcap", operator_name="eve",
                                  bit="PDC 5 blades", rock="sandstone")
        view = LiveView("wall", sink="rrd", rrd_path=rrd, send_interval_s=0.05)
        view.show_session(session_properties(recorder.metadata))
        for device, driver in session.drivers.drivers.items():
            driver.subscribe(view.sample_callback(device))
        view.event("run_started", session.now(), session="wall", operator="eve")
        session.sleep(1.0)
        view.event("run_ended", session.now(), status="finished")
        view.close()
    after = time.time()
    assert view.warning is None
    chunks = _chunks(rrd)
    assert _time_type(chunks) == {"timestamp[ns]"}
    times = [t for c in chunks if TIMELINE in c.to_record_batch().schema.names
             for t in c.to_record_batch().column(TIMELINE).to_pylist()]
    assert len(times) > 100
    assert all(before - 1 <= t.timestamp() <= after + 1 for t in times)  # the real date
    rows = _texts(chunks, EVENTS_ENTITY)
    assert rows[0].startswith("session: rig aberdeen-ddrig")
    assert "bit PDC 5 blades" in rows[0] and "rock sandstone" in rows[0]
    assert "operator eve" in rows[0]
    ended = next(r for r in rows if "run ended" in r or "run_ended" in r)
    assert 0.9 <= float(ended.split()[0]) <= 5.0  # seconds since the start, not since 1970
    props = _property(chunks, "session")
    assert props["operator"] == "eve" and props["rock"] == "sandstone"
    assert props["rig"] == "aberdeen-ddrig" and props["mode"] == "realtime"


def test_a_replayed_simulated_session_stays_on_a_duration_timeline(tmp_path: Path) -> None:
    from rig.view.replay import replay_to_view

    rrd = tmp_path / "replay.rrd"
    view = LiveView("replay", sink="rrd", rrd_path=rrd, display_rate_hz=50)
    replay_to_view(SAMPLE, view, end_s=3.0, display_rate_hz=50)
    view.close()
    chunks = _chunks(rrd)
    assert _time_type(chunks) == {"duration[ns]"}
    props = _property(chunks, "session")
    assert props["rig"] == "aberdeen-ddrig" and props["mode"] == "accelerated"
    assert "2 WOB stacks" in props["protocol"]  # the protocol's description
    assert _texts(chunks, EVENTS_ENTITY)[0].startswith("session: rig aberdeen-ddrig")


@pytest.mark.parametrize("t0, kind", [(0.0, "duration[ns]"), (1.8e9, "timestamp[ns]")])
def test_the_first_time_fixes_the_timeline(tmp_path: Path, t0: float, kind: str) -> None:
    rrd = tmp_path / "t.rrd"
    view = LiveView("t", sink="rrd", rrd_path=rrd)
    view.event("run_started", t0)
    view.columns("load/tob", [t0 + 0.1, t0 + 0.2], [1.0, 2.0])
    view.step_result({"stack_index": 0, "bottom_speed_mean_rpm": 40.0, "tob_mean_Nm": 6.5,
                      "window_end_s": t0 + 0.2})
    view.close()
    assert view.warning is None
    chunks = _chunks(rrd)
    assert _time_type(chunks) == {kind}
    assert [r.split()[0] for r in _texts(chunks, EVENTS_ENTITY)] == ["0.00", "0.20"]


def test_the_tob_chart_shows_the_same_at_every_step_when_only_its_changes_are_logged(
        tmp_path: Path) -> None:
    """The live view logs an entity of the TOB chart again only when its drawing changed;
    read back with rerun's reader, at every step's time each chart entity's latest value is
    the one a view that logs the whole chart at every step shows (and it logged fewer rows)."""
    from rig.view.layout import CURVES_ORIGIN

    class _LogsAll(dict):  # type: ignore[type-arg]
        def get(self, *args: Any) -> Any:
            return object()  # never what was logged: every entity again

    results = []
    t = 0.0
    for stack, wob in ((0, 4e3), (1, 6e3), (2, 8e3)):
        for k, rpm in enumerate((20.0, 40.0, 60.0, 80.0, 100.0, 120.0)):
            t += 5.0
            results.append({"stack_index": stack, "n_disks": stack + 2, "window_end_s": t,
                            "bottom_speed_mean_rpm": rpm * (1.0 + 0.1 * stack),
                            "tob_mean_Nm": 6.0 + stack + 0.5 * k - 0.02 * k * k,
                            "wob_nominal_N": wob})
    rows: dict[str, list[tuple[float, str, Any]]] = {}
    for name in ("changed", "all"):
        rrd = tmp_path / f"{name}.rrd"
        view = LiveView(name, sink="rrd", rrd_path=rrd)
        if name == "all":
            view._chart_logged = _LogsAll()
        for result in results:
            view.step_result(result)
        view.close()
        assert view.warning is None
        found = rows[name] = []
        for chunk in _chunks(rrd):
            if not chunk.entity_path.startswith(f"/{CURVES_ORIGIN}"):
                continue
            batch = chunk.to_record_batch()
            times = batch.column(TIMELINE).to_pylist()
            parts = [n for n in batch.schema.names if ":" in n and not n.startswith("rerun.")]
            columns = [batch.column(n).to_pylist() for n in parts]
            for i, when in enumerate(times):
                seconds = when.total_seconds() if hasattr(when, "total_seconds") else when
                found.append((seconds, chunk.entity_path,
                              tuple(zip(parts, (c[i] for c in columns)))))
    assert 0 < len(rows["changed"]) < 0.6 * len(rows["all"])
    entities = {e for _, e, _ in rows["all"]}
    assert {e for _, e, _ in rows["changed"]} == entities and len(entities) >= 16

    def latest(found: list[tuple[float, str, Any]], at: float) -> dict[str, Any]:
        shown: dict[str, tuple[float, Any]] = {}
        for when, entity, values in sorted(found, key=lambda r: r[0]):
            if when <= at + 1e-9:
                shown[entity] = (when, values)
        return {e: v for e, (_, v) in shown.items()}

    for result in results:
        at = result["window_end_s"]
        assert latest(rows["changed"], at) == latest(rows["all"], at), at
