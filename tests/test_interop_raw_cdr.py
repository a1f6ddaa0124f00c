"""The raw CAN batches (``/can/raw``, schema v3) are a ROS 2 message in CDR: decoded by
mcap_ros2 (another decoder than ours) to the frames our reader gives, and v1/v2 files (22-byte
records) still read to the same frames."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap.writer import Writer
from mcap_ros2.decoder import DecoderFactory

from rig.recording.format import (
    FRAMES_PER_BATCH,
    RAW_SCHEMA_NAME,
    RAW_STRUCT_MESSAGE_ENCODING,
    RAW_STRUCT_SCHEMA,
    RAW_STRUCT_SCHEMA_ENCODING,
    RAW_TOPIC,
    decode_batch,
    encode_batch,
    frame_dtype,
)
from rig.recording.reader import open_recording
from rig.recording.recover import recover_recording
from tests.interop_support import SAMPLE, run_tob


@pytest.fixture(scope="module")
def fresh_tob(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return run_tob(tmp_path_factory.mktemp("tob"))


def _ros2_frames(path: Path) -> tuple[np.ndarray, list[tuple[int, int, int]]]:
    """Every raw frame as mcap_ros2 decodes it, and ``(frames, log_time, publish_time)`` a
    batch."""
    columns: dict[str, list] = {n: [] for n in ("timestamp", "arbitration_id", "flags", "dlc")}
    data = bytearray()
    batches = []
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for schema, channel, message, batch in reader.iter_decoded_messages(
            topics=[RAW_TOPIC], log_time_order=False
        ):
            assert (schema.name, schema.encoding, channel.message_encoding) == (
                RAW_SCHEMA_NAME, "ros2msg", "cdr")
            n = len(batch.timestamp)
            assert len(batch.arbitration_id) == len(batch.flags) == len(batch.dlc) == n
            assert len(batch.data) == 8 * n
            columns["timestamp"] += list(batch.timestamp)
            columns["arbitration_id"] += list(batch.arbitration_id)
            columns["flags"] += list(bytes(batch.flags))
            columns["dlc"] += list(bytes(batch.dlc))
            data += bytes(batch.data)
            batches.append((n, message.log_time, message.publish_time))
    out = np.zeros(len(columns["timestamp"]), dtype=frame_dtype())
    for name, values in columns.items():
        out[name] = values
    out["data"] = np.frombuffer(bytes(data), dtype=np.uint8).reshape(-1, 8)
    return out, batches


@pytest.mark.parametrize("which", ["fresh", "sample"])
def test_mcap_ros2_decodes_the_raw_batches_to_our_frames(which: str, fresh_tob: Path) -> None:
    path = fresh_tob if which == "fresh" else SAMPLE
    decoded, batches = _ros2_frames(path)
    with open_recording(path) as rec:
        ours = rec.frame_array()
        offset = rec.log_time_offset_ns()
        assert rec.frame_count() == len(ours)
    assert len(ours) > 10_000
    assert decoded.tobytes() == ours.tobytes()  # byte for byte, every field
    assert all(0 < n <= FRAMES_PER_BATCH for n, _, _ in batches)
    assert sum(n == FRAMES_PER_BATCH for n, _, _ in batches) >= len(batches) - 20
    start = 0
    for n, log_time, publish_time in batches:  # the clock rules of a raw batch
        first, last = ours["timestamp"][start], ours["timestamp"][start + n - 1]
        assert abs(log_time - offset - round(float(last) * 1e9)) <= 2
        assert abs(publish_time - offset - round(float(first) * 1e9)) <= 2
        start += n


def _as_v2(src: Path, out: Path) -> None:
    """``src`` with its raw batches rewritten as v2 (22-byte records, the same times)."""
    with open(src, "rb") as f, open(out, "wb") as g:
        reader = make_reader(f)
        writer = Writer(g)
        writer.start()
        sid = writer.register_schema("aberdeen.CanFrameBatch.v2", RAW_STRUCT_SCHEMA_ENCODING,
                                     json.dumps(RAW_STRUCT_SCHEMA).encode())
        cid = writer.register_channel(RAW_TOPIC, RAW_STRUCT_MESSAGE_ENCODING, sid)
        for _schema, _channel, message in reader.iter_messages(topics=[RAW_TOPIC],
                                                                log_time_order=False):
            records = decode_batch(message.data).tobytes()
            writer.add_message(cid, message.log_time, records, message.publish_time)
        writer.finish()


def test_v2_v3_and_a_recovered_v3_file_read_the_same_frames(
    fresh_tob: Path, tmp_path: Path
) -> None:
    v2 = tmp_path / "v2.mcap"
    _as_v2(fresh_tob, v2)
    fixed = tmp_path / "fixed.mcap"
    report = recover_recording(fresh_tob, fixed)
    with open_recording(fresh_tob) as a, open_recording(v2) as b, open_recording(fixed) as c:
        frames = a.frame_array()
        assert b.channels[RAW_TOPIC].schema_name == "aberdeen.CanFrameBatch.v2"
        assert b.frame_array().tobytes() == frames.tobytes() == c.frame_array().tobytes()
        assert a.frame_count() == b.frame_count() == c.frame_count() == report["frames"]
        lo, hi = float(frames["timestamp"][5000]), float(frames["timestamp"][9000])
        assert a.frame_array(lo, hi).tobytes() == b.frame_array(lo, hi).tobytes()
        t = frames["timestamp"]
        assert len(a.frame_array(lo, hi)) == int(((t >= lo) & (t <= hi)).sum()) > 4000
        assert [m.data for m in a.frames(lo, lo + 0.01)] == [m.data for m in b.frames(lo, lo + 0.01)]


def test_a_damaged_batch_is_one_clear_error(tmp_path: Path) -> None:
    frames = np.zeros(3, dtype=frame_dtype())
    frames["timestamp"] = [1.0, 2.0, 3.0]
    payload = encode_batch(frames)
    assert decode_batch(payload).tobytes() == frames.tobytes()
    with pytest.raises(ValueError, match="a batch of 3 frames is 96 bytes, found 95"):
        decode_batch(payload[:-1])
    with pytest.raises(ValueError, match="expected a little-endian CDR message"):
        decode_batch(b"\x00\x00\x00\x00" + payload[4:])
