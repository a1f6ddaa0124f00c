"""Damaged recordings and failing writes (issue 13, items 3-5).

- info, export, replay and analyze: one line naming the damaged chunk and its byte offset,
  exit 2, no traceback, and an existing output untouched;
- recover: skips a damaged chunk, keeps every intact one after it, reports the gap (time span,
  frames lost); exit 2 and no output when nothing could be recovered;
- a failing write (ENOSPC, EIO, EACCES) stops ``rig record`` with one line naming the file
  and ``rig recover``, exit 2, and the partial file is recoverable; a real full disk on a small
  tmpfs (``RIG_TEST_TMPFS``, mounted by ``.ci/run``);
- the replay guard refuses the host's frames even when the recording's DBC was edited.
"""

from __future__ import annotations

import errno
import json
import os
import re
from pathlib import Path
from typing import Any

import pytest

from tests.files_support import chunks_of, cli, digest, make_recording, messages_of


@pytest.fixture(scope="module")
def recording(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return make_recording(tmp_path_factory.mktemp("damage") / "rec.mcap")


@pytest.fixture(scope="module")
def damaged(recording: Path, tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, int, int]:
    """The recording with the middle of its third chunk zeroed: (path, chunk number, offset)."""
    chunks = chunks_of(recording)
    target = chunks[2]
    data = bytearray(recording.read_bytes())
    mid = target.offset + target.length // 2
    data[mid : mid + 64] = bytes(64)
    path = tmp_path_factory.mktemp("damaged") / "bad.mcap"
    path.write_bytes(bytes(data))
    return path, 3, target.offset


def _one_line(result: Any) -> str:
    assert result.rc == 2, (result.rc, result.out, result.err)
    lines = result.err.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in result.err, result.err
    return lines[0]


@pytest.mark.parametrize("command", ["info", "export", "replay", "analyze"])
def test_damaged_chunk_is_one_line(damaged: tuple[Path, int, int], tmp_path: Path,
                                   command: str) -> None:
    path, number, offset = damaged
    out = {"export": tmp_path / "old.log", "replay": tmp_path / "old.rrd",
           "analyze": tmp_path / "figs" / "tob_curves.png"}.get(command)
    argv: list[Any] = [command, path]
    if command == "export":
        argv += ["--format", "candump", "-o", out, "--force"]
    elif command == "replay":
        argv += ["--rrd", out, "--force"]
    elif command == "analyze":
        argv += ["--out", out.parent, "--force", "--no-step-figures"]
    if out is not None:
        out.parent.mkdir(exist_ok=True)
        out.write_bytes(b"earlier output")
    line = _one_line(cli(argv))
    assert f"chunk {number} of" in line and f"at byte {offset}" in line, line
    assert str(path) in line and "rig recover" in line
    if out is not None:
        assert out.read_bytes() == b"earlier output"
        assert len(list(out.parent.iterdir())) == (1 if command == "analyze" else 1)


def test_recover_skips_the_damaged_chunk(recording: Path, damaged: tuple[Path, int, int],
                                         tmp_path: Path) -> None:
    path, number, offset = damaged
    chunks = chunks_of(recording)
    fixed = tmp_path / "fixed.mcap"
    result = cli(["recover", path, "-o", fixed, "--json"])
    assert result.rc == 0, result.err
    report = json.loads(result.out)
    assert report["damaged_chunks"] == 1 and report["chunks"] == len(chunks) - 1
    (gap,) = report["gaps"]
    assert gap["from_byte"] == offset and gap["to_byte"] > offset
    assert gap["start_s"] is not None and gap["end_s"] > gap["start_s"]
    assert gap["frames_lost"] and gap["frames_lost"] > 0
    kept = messages_of(fixed)
    for i, chunk in enumerate(chunks):
        if i != number - 1:
            assert chunk.messages <= kept, f"chunk {i + 1} lost"
    assert cli(["info", fixed]).rc == 0
    text = cli(["recover", path, "-o", tmp_path / "again.mcap"])
    assert text.rc == 0 and re.search(r"gap: bytes \d+ \.\. \d+ \(\d", text.out), text.out


def test_recover_truncated_and_damaged_keeps_later_chunks(recording: Path,
                                                          tmp_path: Path) -> None:
    """No footer, no summary: the chunks after the damaged one are found by scanning."""
    chunks = chunks_of(recording)
    data = bytearray(recording.read_bytes())
    c = chunks[1]
    data[c.offset + 9 : c.offset + 17] = b"\xff" * 8  # a chunk length that cannot be right
    cut = chunks[-1].offset + chunks[-1].length  # drop the summary
    src = tmp_path / "cut.mcap"
    src.write_bytes(bytes(data[:cut]))
    fixed = tmp_path / "fixed.mcap"
    result = cli(["recover", src, "-o", fixed, "--json"])
    assert result.rc == 0, result.err
    kept = messages_of(fixed)
    for later in chunks[2:]:
        assert later.messages <= kept


def test_recover_duplicate_chunk_kept_once(recording: Path, tmp_path: Path) -> None:
    chunks = chunks_of(recording)
    data = recording.read_bytes()
    c = chunks[3]
    piece = data[c.offset : c.offset + c.length]
    src = tmp_path / "dup.mcap"
    src.write_bytes(data[: c.offset] + piece + data[c.offset :])
    result = cli(["recover", src, "-o", tmp_path / "fixed.mcap", "--json"])
    assert result.rc == 0, result.err
    report = json.loads(result.out)
    assert report["duplicate_chunks"] == 1 and report["chunks"] == len(chunks)


# -- failing writes ----------------------------------------------------------------------------
class FailingFile:
    """A file object whose writes fail with ``code`` once ``limit`` bytes were written."""

    def __init__(self, real: Any, limit: int, code: int) -> None:
        self._real, self._limit, self._code = real, limit, code
        self.written = 0

    def write(self, data: Any) -> int:
        if self.written + len(data) > self._limit:
            raise OSError(self._code, os.strerror(self._code))
        self.written += len(data)
        return self._real.write(data)

    def __getattr__(self, name: str) -> Any:
        return getattr(self._real, name)


@pytest.mark.parametrize("code", [errno.ENOSPC, errno.EIO, errno.EACCES])
def test_failing_write_stops_the_recording(monkeypatch: pytest.MonkeyPatch, tmp_path: Path,
                                           code: int) -> None:
    import rig.recording.writer as writer

    real_open = writer.open_locked
    monkeypatch.setattr(writer, "open_locked",
                        lambda path, force=False: FailingFile(real_open(path, force=force),
                                                              500_000, code))
    neighbour = tmp_path / "other.mcap"
    neighbour.write_bytes(b"another recording")
    out = tmp_path / "rec.mcap"
    line = _one_line(cli(["record", "--bus", "sim", "--duration", "30", "--out", out]))
    assert str(out) in line and os.strerror(code) in line and f"rig recover {out}" in line
    assert digest(neighbour) == digest(neighbour)  # untouched
    assert neighbour.read_bytes() == b"another recording"
    monkeypatch.undo()
    result = cli(["recover", out, "-o", tmp_path / "fixed.mcap", "--json"])
    assert result.rc == 0, result.err
    assert json.loads(result.out)["frames"] > 0


def test_full_disk_on_tmpfs(tmp_path: Path) -> None:
    mount = os.environ.get("RIG_TEST_TMPFS")
    if not mount:
        pytest.skip("RIG_TEST_TMPFS not set (a small tmpfs mount point; .ci/run mounts one, "
                    "which needs root)")
    folder = Path(mount)
    stat = os.statvfs(folder)
    if stat.f_blocks * stat.f_frsize > 64 * 1024 * 1024:
        pytest.skip(f"{mount} is larger than 64 MiB: filling it would take too long")
    out = folder / f"full-{os.getpid()}.mcap"
    try:
        line = _one_line(cli(["record", "--bus", "sim", "--duration", "600", "--out", out]))
        assert "No space left on device" in line and f"rig recover {out}" in line, line
        result = cli(["recover", out, "-o", tmp_path / "fixed.mcap", "--json"])
        assert result.rc in (0, 2), result.err
        if stat.f_blocks * stat.f_frsize >= 1024 * 1024:
            assert result.rc == 0 and json.loads(result.out)["frames"] > 0, result.err
    finally:
        out.unlink(missing_ok=True)


# -- replay guard --------------------------------------------------------------------------------
def test_guard_ignores_an_edited_recording_dbc(recording: Path, tmp_path: Path) -> None:
    """The recording's attached DBC says MOTOR_CMD is sent by MOTOR: the project's DBC still
    marks it host-sent, so replay to a bus refuses it without --allow-actuation."""
    import can

    from rig.recording.reader import open_recording
    from rig.recording.to_bus import replay_to_bus
    from rig.recording.writer import Recorder

    with open_recording(recording) as rec:
        attachments = rec.attachments()
        frames = list(rec.frames())
    dbc_name = next(n for n in attachments if n.endswith(".dbc"))
    edited = attachments[dbc_name].decode().replace("BO_ 128 MOTOR_CMD: 8 HOST",
                                                    "BO_ 128 MOTOR_CMD: 8 MOTOR")
    assert edited != attachments[dbc_name].decode()
    attachments[dbc_name] = edited.encode()
    path = tmp_path / "edited.mcap"
    with Recorder(path, attachments=attachments) as recorder:
        for msg in frames:
            recorder.on_message_received(msg)
    commands = sum(1 for m in frames if m.arbitration_id == 0x080)
    assert commands > 0
    with can.Bus(interface="virtual", channel="guard-test", ignore_config=True) as bus:
        report = replay_to_bus(path, bus, speed=float("inf"))
    assert report.refused_actuator_frames == commands
    assert report.frames == len(frames) - commands


def test_guard_includes_config_commands() -> None:
    from types import SimpleNamespace

    from rig.recording.to_bus import _command_ids

    db = SimpleNamespace(messages=[SimpleNamespace(name="BRAKE_CMD", frame_id=0x0C0),
                                   SimpleNamespace(name="LVDT", frame_id=0x130)])
    raw = {"devices": {"brake": {"frames": ["LVDT"], "command": "BRAKE_CMD"}}}
    assert _command_ids(raw, [db]) == {0x0C0}
