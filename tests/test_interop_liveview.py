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
