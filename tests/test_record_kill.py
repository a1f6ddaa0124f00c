"""A recording process killed with SIGKILL loses at most its last second; rig recover rebuilds
it. Ctrl-C finishes the file."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from rig.cli import main
from rig.recording.reader import open_recording
from tests.record_helpers import require_simulated_rig

ROOT = Path(__file__).resolve().parents[1]

# Records the simulated rig paced to the wall clock (sim time never runs ahead of wall time),
# printing the simulated time reached after each slice, until it is killed.
CHILD = r"""
import sys, time
from rig.recording.writer import record_session
from rig.session.core import Session
with Session("sim", seed=3) as s:
    rec = record_session(s, sys.argv[1])
    s.motor.enable()
    s.motor.set_speed_rpm(30.0)
    start = time.monotonic()
    while True:
        s.sleep(0.02)
        while time.monotonic() - start < s.now():
            time.sleep(0.002)
        print(f"{s.now():.4f}", flush=True)
"""


@pytest.mark.slow
def test_sigkill_loses_at_most_one_second(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    require_simulated_rig()
    path = tmp_path / "killed.mcap"
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(ROOT), *sys.path]))
    child = subprocess.Popen(
        [sys.executable, "-c", CHILD, str(path)],
        cwd=ROOT,
        env=env,
        stdout=subprocess.PIPE,
        text=True,
    )
    reached = 0.0
    try:
        assert child.stdout is not None
        deadline = time.monotonic() + 60
        while reached < 3.5 and time.monotonic() < deadline:
            line = child.stdout.readline()
            if not line:
                break
            reached = float(line)
    finally:
        child.send_signal(signal.SIGKILL)
        child.wait(10)
    assert reached >= 3.5, "the recording child did not get going"
    # the file is unfinished: one clear error, pointing to rig recover
    capsys.readouterr()
    assert main(["info", str(path)]) == 2
    assert "rig recover" in capsys.readouterr().err

    fixed = tmp_path / "fixed.mcap"
    assert main(["recover", str(path), "-o", str(fixed), "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert not report["complete"] and report["frames"] > 0
    assert report["end_s"] >= reached - 1.0, report
    with open_recording(fixed) as rec:
        summary = rec.summary()
        frames = list(rec.frames())
        assert set(rec.metadata()) >= {"rig", "session", "software"}
        assert {"rig.yaml", "aberdeen.dbc"} <= set(rec.attachments())
        samples = sum(1 for _ in rec.messages("/devices/dynamometer"))
    assert summary["frames"] == report["frames"] == len(frames)
    assert summary["end_s"] >= reached - 1.0
    # what was recovered is whole: the dynamometer counters run on without a gap
    dyn = [f for f in frames if f.arbitration_id == 0x101]
    gaps = [(b.data[7] - a.data[7]) % 256 for a, b in zip(dyn, dyn[1:])]
    assert gaps and set(gaps) == {1}
    assert samples >= len(dyn) - 1


@pytest.mark.slow
def test_ctrl_c_finishes_the_file(tmp_path: Path) -> None:
    require_simulated_rig()
    path = tmp_path / "interrupted.mcap"
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(ROOT), *sys.path]))
    child = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "rig.cli",
            "record",
            "--bus",
            "sim",
            "--out",
            str(path),
            "--duration",
            "100000",
        ],
        cwd=ROOT,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and (not path.exists() or path.stat().st_size < 200_000):
        time.sleep(0.1)
    child.send_signal(signal.SIGINT)
    out, err = child.communicate(timeout=60)
    assert child.returncode == 130, err
    assert "Traceback" not in err
    with open_recording(path) as rec:  # finished: summary and indexes written
        summary = rec.summary()
        assert "recorder" in rec.metadata()
    assert summary["frames"] > 1000 and summary["duration_s"] > 0.2
    assert "interrupted" in out
