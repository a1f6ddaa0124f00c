"""The recorder's writer process (``Recorder(..., process=True)``, what ``rig run`` uses): the
file contract of the thread holds there too. (That it records what the thread records is in
tests/test_drivers_columnar.py, beside the columnar and bus paths.)"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import can
import pytest

from rig.errors import RecordingError
from rig.recording.reader import open_recording

ROOT = Path(__file__).resolve().parents[1]


def _frames(n: int, start_s: float = 0.0) -> list[can.Message]:
    return [can.Message(timestamp=start_s + i * 1e-3, arbitration_id=0x100 + i % 7,
                        is_extended_id=False, data=bytes([(i + k) % 256 for k in range(8)]),
                        is_rx=True)
            for i in range(n)]


def test_frames_events_and_a_flush_reach_the_file(tmp_path: Path) -> None:
    from rig.recording.writer import Recorder

    path = tmp_path / "p.mcap"
    sent = _frames(3000)
    with Recorder(path, process=True, metadata={"session": {"operator": "ada"}}) as rec:
        for m in sent[:1500]:
            rec.on_message_received(m)
        rec.event("step_done", 1.0, step_id=3)
        rec.flush()
        rec.flush()  # pipelined: the first is on disk once the second returns
        assert rec.stats.frames == 1500 and rec.stats.flushes >= 1
        for m in sent[1500:]:
            rec.on_message_received(m)
    assert rec.stats.frames == 3000 and rec.stats.events == 1
    with open_recording(path) as reader:
        back = list(reader.frames())
        events = [m for _, m in reader.messages("/events")]
        meta = reader.metadata()
    assert [(m.timestamp, m.arbitration_id, bytes(m.data)) for m in back] == \
        [(m.timestamp, m.arbitration_id, bytes(m.data)) for m in sent]
    assert events == [{"kind": "step_done", "t_s": 1.0, "step_id": 3}]
    assert meta["session"]["operator"] == "ada" and meta["recorder"]["frames"] == "3000"


def test_the_writer_process_holds_the_lock(tmp_path: Path) -> None:
    from rig.output import OutputError, open_locked
    from rig.recording.writer import Recorder

    path = tmp_path / "locked.mcap"
    rec = Recorder(path, process=True)
    try:
        rec.on_message_received(_frames(1)[0])
        rec.flush()  # the process has the file by now (the recorder's own copy is closed)
        with pytest.raises(OutputError, match="locked by"):
            open_locked(path, force=True)
    finally:
        rec.close()
    open_locked(path, force=True).close()  # free once finished


def test_a_failing_disk_in_the_process_is_one_line_naming_rig_recover(
        monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    """/dev/full: every write of the process fails with ENOSPC."""
    import rig.recording.writer as writer

    monkeypatch.setattr(writer, "open_locked", lambda path, force=False: open("/dev/full", "wb"))
    path = tmp_path / "full.mcap"
    rec = writer.Recorder(path, process=True)
    with pytest.raises(RecordingError) as caught:
        for k in range(50):  # the start fits the file's buffer; frames overflow it
            for m in _frames(2000, start_s=k * 2.0):
                rec.on_message_received(m)
            rec.flush()
            time.sleep(0.05)
    line = str(caught.value)
    assert "\n" not in line and "No space left on device" in line, line
    assert f"rig recover {path}" in line and "it stopped after" in line
    with pytest.raises(RecordingError, match="No space left on device"):
        rec.close()


CHILD = r"""
import os, signal, sys
import can
from rig.recording.writer import Recorder
rec = Recorder(sys.argv[1], process=True)
for i in range(5000):
    rec.on_message_received(can.Message(timestamp=i * 1e-3, arbitration_id=0x101,
                                        is_extended_id=False, data=bytes(8)))
rec.flush()
rec.flush()
print("flushed", flush=True)
os.kill(os.getpid(), signal.SIGKILL)
"""


def test_the_process_finishes_the_file_when_the_session_is_killed(tmp_path: Path) -> None:
    path = tmp_path / "orphan.mcap"
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(ROOT), *sys.path]))
    done = subprocess.run([sys.executable, "-c", CHILD, str(path)], cwd=ROOT, env=env,
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == -signal.SIGKILL and "flushed" in done.stdout, done.stderr
    deadline = time.monotonic() + 120
    summary: Any = None
    last_error: Any = None
    while time.monotonic() < deadline:  # the writer process finishes on its own
        try:
            with open_recording(path) as reader:
                summary = reader.summary()
                frames = reader.frame_count()
                recorder = reader.metadata().get("recorder")
            if recorder is not None:
                break
        except Exception as err:  # not finished yet
            last_error = err
        time.sleep(0.2)
    assert summary is not None and recorder is not None, f"not finished: {last_error!r}"
    assert frames == 5000 and recorder["frames"] == "5000"


@pytest.mark.parametrize("realtime", [False, True])
def test_only_an_accelerated_session_records_through_a_process(tmp_path: Path,
                                                              realtime: bool) -> None:
    """``record_session(..., process=True)`` (what ``rig run`` asks for) starts a writer
    process for the accelerated rig only; a real-time session keeps the writer thread (in the
    TCG guest a writer process held a real-time run's flush past its timeout). Judged on the
    processes that exist while recording and on the file read back."""
    from rig.recording.writer import record_session
    from rig.session.core import Session

    path = tmp_path / f"rt{int(realtime)}.mcap"
    with Session("sim", realtime=realtime, seed=1) as session:
        recorder = record_session(session, path, process=True)
        session.sleep(0.3)
        writers = _children_running("rig.recording.writer_process")
        recorder.close()
    assert len(writers) == (0 if realtime else 1)
    with open_recording(path) as reader:
        frames = list(reader.frames())
        meta = reader.metadata()
    assert len(frames) > 500  # ~3,870 frames per simulated second
    assert meta["session"]["mode"] == ("realtime" if realtime else "accelerated")


def _children_running(text: str) -> list[int]:
    """This process's children whose command line holds ``text`` (from /proc)."""
    found = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            ppid = int(stat.read_text().rsplit(")", 1)[1].split()[1])
            cmdline = (stat.parent / "cmdline").read_bytes().replace(b"\0", b" ").decode()
        except (OSError, ValueError, IndexError):
            continue
        if ppid == os.getpid() and text in cmdline:
            found.append(int(stat.parent.name))
    return found


def test_a_drain_crosses_the_pipe_as_one_batch_and_comes_back_in_order() -> None:
    """The frame batches of a drain are joined into one for the pipe (the host's frames cut
    them into hundreds otherwise) and the process gets back the list of today: every item
    in order, each run of batches as one batch with the same frames. 500 random drains of
    batches, packed host frames and empty batches."""
    import random

    import numpy as np

    from drivers import FrameBatch
    from rig.recording.writer_process import _merged, _unmerged

    rng = random.Random(11)

    def batch(n: int, start: int) -> FrameBatch:
        t = np.arange(start, start + n, dtype=float)
        return FrameBatch(t, np.arange(n, dtype=np.int64) + 0x100, np.full(n, 8),
                          np.full((n, 8), start % 251, dtype=np.uint8))

    def runs(items: list[Any]) -> list[Any]:  # consecutive batches as one, empty ones out
        out: list[Any] = []
        for item in items:
            if type(item) is FrameBatch:
                if not len(item):
                    continue
                if out and type(out[-1]) is FrameBatch:
                    out[-1] = FrameBatch(*(np.concatenate(c) for c in zip(out[-1], item)))
                    continue
            out.append(item)
        return out

    for _ in range(500):
        items: list[Any] = []
        k = 0
        for _ in range(rng.randint(0, 30)):
            if rng.random() < 0.7:
                n = rng.choice([0, 1, 5, 40])
                items.append(batch(n, k))
                k += n
            else:
                items.append(bytes([rng.randrange(256)]) * 22)
        wire = _merged(items)
        if sum(type(i) is FrameBatch for i in items) >= 2:
            assert sum(type(i) is FrameBatch for i in wire) == 1  # one array on the pipe
        back, expected = runs(_unmerged(wire)), runs(items)
        assert len(back) == len(expected)
        for x, y in zip(back, expected):
            assert type(x) is type(y)
            if type(x) is FrameBatch:
                for cx, cy in zip(x, y):
                    np.testing.assert_array_equal(cx, cy)
            else:
                assert x == y
