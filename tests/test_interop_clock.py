"""One clock per file, read back with the ``mcap`` library from real recordings.

Every ``log_time`` and attachment time is on the recording clock (wall-clock UTC); a simulated
session is anchored to the wall-clock time it started at, its simulated times kept as fields;
``publish_time`` is never after ``log_time``. A file that lost its attachments is analysed with
a warning naming what was used instead. Old files (raw batches ``CanFrameBatch.v1``, nulls in
the JSON, no clock record) are still read.
"""

from __future__ import annotations

import datetime as dt
import json
import time
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap.writer import Writer
from mcap_ros2.decoder import DecoderFactory

from rig.cli import main
from rig.recording.format import (
    DEVICE_TOPIC_PREFIX,
    FRAME_STRUCT,
    RAW_STRUCT_MESSAGE_ENCODING,
    RAW_STRUCT_SCHEMA,
    RAW_STRUCT_SCHEMA_ENCODING,
    RAW_TOPIC,
)
from rig.recording.reader import open_recording
from tests.interop_support import SAMPLE, run_tob


@pytest.fixture(scope="module")
def fresh(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, int, int]:
    """A fresh ``rig run tob`` recording, with the wall clock (ns) before and after the run."""
    before = time.time_ns()
    path = run_tob(tmp_path_factory.mktemp("tob"))
    return path, before, time.time_ns()


def _read(path: Path) -> tuple[object, list[tuple[object, object, object]], dict, list]:
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        messages = list(reader.iter_messages())
        metadata = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
        attachments = list(reader.iter_attachments())
    return summary, messages, metadata, attachments


def _check_one_clock(path: Path) -> tuple[int, int]:
    """The rules of one clock; returns (offset_ns, first log_time)."""
    summary, messages, metadata, attachments = _read(path)
    clock = metadata["clock"]
    offset = int(clock["log_time_offset_ns"])
    assert clock["bus_clock"] == "simulated"
    raw = 0
    ros2 = DecoderFactory()
    for _schema, channel, message in messages:
        assert message.publish_time <= message.log_time, channel.topic
        if channel.topic == RAW_TOPIC:
            decode = ros2.decoder_for(channel.message_encoding, _schema)  # independent
            assert decode is not None, (channel.message_encoding, _schema)
            times = decode(message.data).timestamp
            first, last = times[0], times[-1]
            assert abs(message.log_time - offset - round(last * 1e9)) <= 2
            assert abs(message.publish_time - offset - round(first * 1e9)) <= 2
            raw += 1
        elif channel.topic.startswith(DEVICE_TOPIC_PREFIX):
            sample = json.loads(message.data)
            assert "t_s" in sample  # the device's sample time, a field
            assert abs(message.log_time - offset - round(sample["rx_time_s"] * 1e9)) <= 2
        elif channel.topic == "/events":
            event = json.loads(message.data)
            assert abs(message.log_time - offset - round(event["t_s"] * 1e9)) <= 2
    assert raw > 10
    stats = summary.statistics
    # a real date: the session's own start (metadata), not 1970
    started = dt.datetime.fromisoformat(metadata["session"]["started_utc"]).timestamp()
    assert abs(stats.message_start_time / 1e9 - started) < 5
    # attachments at the start of the recording, inside its time range: a time filter over
    # the file's range keeps them
    assert {a.name for a in attachments} >= {"rig.yaml", "aberdeen.dbc"}
    for a in attachments:
        assert a.log_time == a.create_time == int(clock["started_ns"])
        assert stats.message_start_time - 10**6 <= a.log_time <= stats.message_end_time
    return offset, stats.message_start_time


def test_the_shipped_sample_has_one_clock() -> None:
    _check_one_clock(SAMPLE)


def test_a_fresh_recording_is_anchored_when_it_ran(fresh: tuple[Path, int, int]) -> None:
    path, before, after = fresh
    _offset, first = _check_one_clock(path)
    assert before <= first <= after  # log times start at the wall-clock time of the run
    with open_recording(path) as rec:  # the readers take the bus clock back out
        start_ns, end_ns = rec.time_range_ns()
        assert 0 <= start_ns < 10**8 and 11e9 < end_ns < 14e9  # 12 s of simulated time
        frames = rec.frame_array(2.0, 3.0)
        assert frames["timestamp"].min() >= 2.0 and frames["timestamp"].max() <= 3.0
        assert len(frames) > 3000


def _without_attachments(src: Path, dst: Path) -> None:
    """``src`` copied message by message with the mcap library, minus its attachments (what a
    time-filtering tool that dropped them leaves)."""
    with open(src, "rb") as f, open(dst, "wb") as out:
        reader = make_reader(f)
        summary = reader.get_summary()
        writer = Writer(out)
        writer.start()
        schema_ids = {sid: writer.register_schema(s.name, s.encoding, s.data)
                      for sid, s in summary.schemas.items()}
        channel_ids = {cid: writer.register_channel(c.topic, c.message_encoding,
                                                    schema_ids[c.schema_id], c.metadata)
                       for cid, c in summary.channels.items()}
        for m in reader.iter_metadata():
            writer.add_metadata(m.name, m.metadata)
        for _s, channel, message in reader.iter_messages(log_time_order=False):
            writer.add_message(channel_ids[channel.id], message.log_time, message.data,
                               message.publish_time, message.sequence)
        writer.finish()


def test_a_file_without_attachments_is_analysed_with_a_warning(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    stripped = tmp_path / "stripped.mcap"
    _without_attachments(SAMPLE, stripped)
    with open_recording(stripped) as rec:
        assert rec.attachment_names() == []
    capsys.readouterr()
    assert main(["analyze", str(stripped), "--no-figures", "--json"]) == 0
    captured = capsys.readouterr()
    warnings = [line for line in captured.err.splitlines() if "warning" in line]
    assert any("no attached rig.yaml" in w and "rig.yaml instead" in w for w in warnings), warnings
    assert any("no attached DBC" in w and "aberdeen.dbc instead" in w for w in warnings)
    assert json.loads(captured.out)["sources"]["warnings"]
    # the intact sample: no warning
    assert main(["analyze", str(SAMPLE), "--no-figures", "--json"]) == 0
    assert "warning" not in capsys.readouterr().err


def write_v1_recording(path: Path) -> list[tuple[float, int, bytes]]:
    """A recording as the recorder wrote it before the one-clock format: raw batches
    ``CanFrameBatch.v1`` (log_time = first frame, publish_time = last, bus clock), device
    samples with ``null`` for a missing value, no ``clock`` record. Returns the frames."""
    frames = [(0.001 * k, 0x100 + (k % 3), bytes([k & 0xFF] * 8)) for k in range(3000)]
    with open(path, "wb") as f:
        writer = Writer(f, chunk_size=4096)
        writer.start()
        raw_schema = dict(RAW_STRUCT_SCHEMA, title="aberdeen.CanFrameBatch.v1")
        sid = writer.register_schema("aberdeen.CanFrameBatch.v1", RAW_STRUCT_SCHEMA_ENCODING,
                                     json.dumps(raw_schema).encode())
        raw = writer.register_channel(RAW_TOPIC, RAW_STRUCT_MESSAGE_ENCODING, sid)
        schema = {"type": "object", "properties": {
            "t_s": {"type": ["number", "null"]}, "rx_time_s": {"type": ["number", "null"]},
            "counter": {"type": "integer"}, "fz_N": {"type": ["number", "null"]}}}
        jid = writer.register_schema("aberdeen.DynamometerSample", "jsonschema",
                                     json.dumps(schema).encode())
        dyn = writer.register_channel("/devices/dynamometer", "json", jid)
        for start in range(0, len(frames), 500):
            batch = frames[start:start + 500]
            payload = b"".join(FRAME_STRUCT.pack(t, i, 0x40, 8, d) for t, i, d in batch)
            writer.add_message(raw, round(batch[0][0] * 1e9), payload, round(batch[-1][0] * 1e9))
            for t, _i, _d in batch[::100]:
                fz = None if start == 500 else 1000.0 + t
                sample = {"t_s": t, "rx_time_s": t, "counter": int(t * 1000) & 0xFF, "fz_N": fz}
                writer.add_message(dyn, round(t * 1e9), json.dumps(sample).encode(),
                                   round(t * 1e9))
        writer.finish()
    return frames


def test_old_files_are_still_read(tmp_path: Path) -> None:
    path = tmp_path / "v1.mcap"
    frames = write_v1_recording(path)
    with open_recording(path) as rec:
        assert rec.log_time_offset_ns() == 0
        assert rec.time_range_ns() == (0, round(frames[-1][0] * 1e9))
        back = rec.frame_array()
        assert back["timestamp"].tolist() == [t for t, _, _ in frames]
        window = rec.frame_array(0.7499, 1.2501)  # across batch boundaries (0.5 s, 1.0 s)
        expected = [t for t, _, _ in frames if 0.7499 <= t <= 1.2501]
        assert window["timestamp"].tolist() == expected
        assert np.all(window["arbitration_id"] >= 0x100)


def test_a_recovered_recording_keeps_its_clock(tmp_path: Path) -> None:
    from rig.recording.recover import recover_recording

    cut = tmp_path / "cut.mcap"
    data = SAMPLE.read_bytes()
    cut.write_bytes(data[: len(data) * 2 // 3])  # a recording cut by a crash
    report = recover_recording(cut, tmp_path / "fixed.mcap")
    with open_recording(SAMPLE) as whole, open_recording(tmp_path / "fixed.mcap") as fixed:
        assert fixed.log_time_offset_ns() == whole.log_time_offset_ns() > 0
        start_ns, end_ns = fixed.time_range_ns()
    # the report is on the bus clock (simulated seconds), as rig info is
    assert report["start_s"] == pytest.approx(start_ns / 1e9, abs=1e-6) and report["start_s"] < 0.01
    assert report["end_s"] == pytest.approx(end_ns / 1e9, abs=1e-6) and 2 < report["end_s"] < 12.2
