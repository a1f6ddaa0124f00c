"""Recordings for other tools: per-frame MCAP (ROS 2 can_msgs/msg/Frame), MF4, ``.mcap`` in
python-can (entry points), per-device tables and ``to_dataframe``. Each output is read back by
another library than the one that wrote it (mcap + mcap_ros2, python-can, pandas)."""

from __future__ import annotations

import csv
import subprocess
import sys
from pathlib import Path

import can
import numpy as np
import pytest
from mcap.reader import make_reader

from rig.cli import main
from rig.recording.reader import open_recording
from tests.foxglove_schema import foxglove_report
from tests.interop_support import SAMPLE
from tests.test_interop_clock import write_v1_recording


def _flags(m: can.Message) -> tuple[int, bool, bool, bool, int, bytes]:
    return (m.arbitration_id, m.is_remote_frame, m.is_extended_id, m.is_error_frame, m.dlc,
            bytes(m.data))


def test_mcap_frames_read_back_as_ros2_frames(tmp_path: Path) -> None:
    decoder = pytest.importorskip("mcap_ros2.decoder")
    out = tmp_path / "frames.mcap"
    assert main(["export", str(SAMPLE), "--format", "mcap-frames", "-o", str(out)]) == 0
    with open_recording(SAMPLE) as rec:
        frames = rec.frame_array()
        offset = rec.log_time_offset_ns()
        attachments = rec.attachment_names()
    with open(out, "rb") as f:
        reader = make_reader(f, decoder_factories=[decoder.DecoderFactory()])
        assert reader.get_header().profile == "ros2"
        decoded = list(reader.iter_decoded_messages(log_time_order=False))
        assert sorted(a.name for a in reader.iter_attachments()) == sorted(attachments)
    assert len(decoded) == len(frames) > 40_000
    for (schema, channel, message, frame), src in zip(decoded, frames):
        assert schema.name == "can_msgs/msg/Frame" and channel.message_encoding == "cdr"
        assert frame.id == int(src["arbitration_id"]) and frame.dlc == int(src["dlc"])
        assert bytes(frame.data) == src["data"].tobytes()
        assert not (frame.is_rtr or frame.is_extended or frame.is_error)
        stamp = frame.header.stamp.sec * 10**9 + frame.header.stamp.nanosec
        assert stamp == message.log_time == message.publish_time
        assert abs(stamp - offset - round(float(src["timestamp"]) * 1e9)) <= 1
    report = foxglove_report(out)  # Foxglove reads cdr + ros2msg: nothing skipped
    assert report.skipped == {} and report.shown == {"/can/frames": "can_msgs/msg/Frame"}


def test_mf4_reads_back_with_python_can(tmp_path: Path) -> None:
    pytest.importorskip("asammdf")
    out = tmp_path / "frames.mf4"
    assert main(["export", str(SAMPLE), "--format", "mf4", "-o", str(out),
                 "--from", "1", "--to", "2"]) == 0
    with open_recording(SAMPLE) as rec:
        t0 = rec.time_range_ns()[0] / 1e9
        expected = list(rec.frames(t0 + 1, t0 + 2))
    back = list(can.LogReader(out))
    assert len(back) == len(expected) > 3000
    assert [_flags(m) for m in back] == [_flags(m) for m in expected]
    gaps = np.diff([m.timestamp for m in back]) - np.diff([m.timestamp for m in expected])
    assert np.abs(gaps).max() < 1e-6


def test_python_can_reads_and_writes_mcap(tmp_path: Path) -> None:
    """The entry points registered in pyproject.toml: can.LogReader / can.Logger by suffix."""
    with open_recording(SAMPLE) as rec:
        expected = list(rec.frames())
    with can.LogReader(SAMPLE) as reader:
        back = list(reader)
    assert [_flags(m) for m in back] == [_flags(m) for m in expected]
    out = tmp_path / "logged.mcap"
    with can.Logger(out) as logger:
        for m in expected[:5000]:
            logger.on_message_received(m)
    with open_recording(out) as rec:
        again = list(rec.frames())
    assert [_flags(m) for m in again] == [_flags(m) for m in expected[:5000]]
    assert [m.timestamp for m in again] == [m.timestamp for m in expected[:5000]]


def test_can_logconvert_turns_a_recording_into_blf(tmp_path: Path) -> None:
    out = tmp_path / "sample.blf"
    proc = subprocess.run([sys.executable, "-m", "can.logconvert", str(SAMPLE), str(out)],
                          capture_output=True, text=True, timeout=300, check=False)
    assert proc.returncode == 0, proc.stderr[-2000:]
    with open_recording(SAMPLE) as rec:
        n = rec.frame_count()
    assert sum(1 for m in can.LogReader(out) if not m.is_error_frame) == n


def test_per_device_tables_have_only_their_columns(tmp_path: Path) -> None:
    out = tmp_path / "tables"
    assert main(["export", str(SAMPLE), "--format", "csv-tables", "-o", str(out)]) == 0
    with open_recording(SAMPLE) as rec:
        for topic in rec.device_topics():
            device = topic.rsplit("/", 1)[1]
            with open(out / f"{device}.csv", newline="") as f:
                rows = list(csv.DictReader(f))
            assert len(rows) == rec.channels[topic].messages
            assert list(rows[0]) == [*rec.schema(topic)["properties"], "log_time"]
            assert all(v != "" for row in rows[:200] for v in row.values())  # no empty columns
            first = next(rec.messages(topic))[1]
            assert float(rows[0]["t_s"]) == first["t_s"]


def test_parquet_tables_equal_to_dataframe(tmp_path: Path) -> None:
    pd = pytest.importorskip("pandas")
    pytest.importorskip("pyarrow")
    out = tmp_path / "tables"
    assert main(["export", str(SAMPLE), "--format", "parquet", "-o", str(out),
                 "--device", "dynamometer", "--json"]) == 0
    assert [p.name for p in out.iterdir()] == ["dynamometer.parquet"]
    back = pd.read_parquet(out / "dynamometer.parquet")
    with open_recording(SAMPLE) as rec:
        frame = rec.to_dataframe("dynamometer")
        raw = [m for _, m in rec.messages("/devices/dynamometer")]
    pd.testing.assert_frame_equal(back, frame, check_like=False)
    assert len(frame) == len(raw) and frame["mz_Nm"].tolist() == [m["mz_Nm"] for m in raw]
    assert frame["t_s"].is_monotonic_increasing and str(frame["log_time"].dt.tz) == "UTC"


def test_to_dataframe_of_an_old_file_reads_nulls_as_nan(tmp_path: Path) -> None:
    pytest.importorskip("pandas")
    path = tmp_path / "v1.mcap"
    write_v1_recording(path)
    with open_recording(path) as rec:
        frame = rec.to_dataframe("dynamometer")
        raw = [m for _, m in rec.messages("/devices/dynamometer")]
    assert len(frame) == len(raw) == 30
    missing = [m["fz_N"] is None for m in raw]
    assert 0 < sum(missing) < len(raw)
    assert frame["fz_N"].isna().tolist() == missing and frame["fz_N"].dtype == np.float64


def test_unknown_device_is_one_line(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    capsys.readouterr()
    assert main(["export", str(SAMPLE), "--format", "csv-tables", "-o", str(tmp_path / "t"),
                 "--device", "gyro"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "no channel /devices/gyro" in err and "dynamometer" in err
