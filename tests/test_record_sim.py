"""Recording the simulated rig: counts, frames, exports, schemas, metadata, bad input."""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import can
import pytest

from rig.cli import main
from rig.errors import RecordingError
from rig.recording.reader import FRAME_FLAGS, RAW_TOPIC, open_recording
from tests.record_helpers import RecordedSession, record_sim

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def recorded(tmp_path_factory: pytest.TempPathFactory) -> RecordedSession:
    return record_sim(tmp_path_factory.mktemp("rec") / "session.mcap", duration_s=3.0)


def _cli_json(capsys: pytest.CaptureFixture[str], *argv: str) -> dict:
    capsys.readouterr()
    assert main(list(argv)) == 0
    return json.loads(capsys.readouterr().out)


def _same_frame(a: can.Message, b: can.Message) -> bool:
    return (
        a.arbitration_id == b.arbitration_id
        and bytes(a.data) == bytes(b.data)
        and a.dlc == b.dlc
        and a.is_extended_id == b.is_extended_id
        and a.is_remote_frame == b.is_remote_frame
        and a.is_error_frame == b.is_error_frame
    )


def test_info_counts_match_what_the_bus_carried(
    recorded: RecordedSession, capsys: pytest.CaptureFixture[str]
) -> None:
    info = _cli_json(capsys, "info", str(recorded.path), "--json")
    assert set(info) >= {"duration_s", "frames", "channels", "metadata", "attachments"}
    assert info["frames"] == len(recorded.frames) == recorded.stats.frames > 1000
    for device, n in recorded.samples.items():
        assert info["channels"][f"/devices/{device}"]["messages"] == n > 0
    assert info["channels"]["/events"]["messages"] == len(recorded.events)
    assert info["channels"]["/results/steps"]["messages"] == len(recorded.steps)
    # 3 s of device time, the first frame after a few ms
    span = recorded.frames[-1].timestamp - recorded.frames[0].timestamp
    assert info["duration_s"] == pytest.approx(span, abs=0.05)
    assert {"rig", "session", "software", "recorder"} <= set(info["metadata"])
    assert {"rig.yaml", "aberdeen.dbc"} <= set(info["attachments"])


def test_frames_come_back_exactly(recorded: RecordedSession) -> None:
    with open_recording(recorded.path) as rec:
        back = list(rec.frames())
    assert len(back) == len(recorded.frames)
    for a, b in zip(recorded.frames, back):
        assert _same_frame(a, b), (a, b)
        assert a.timestamp == b.timestamp  # float64 stored as is


def test_frames_time_window(recorded: RecordedSession) -> None:
    t = [m.timestamp for m in recorded.frames]
    lo, hi = t[0] + 1.0, t[0] + 2.0
    expected = [m for m in recorded.frames if lo <= m.timestamp <= hi]
    with open_recording(recorded.path) as rec:
        got = list(rec.frames(lo, hi))
    assert len(got) == len(expected) > 0
    assert all(_same_frame(a, b) for a, b in zip(expected, got))


def test_export_candump_reads_back_with_logreader(
    recorded: RecordedSession, tmp_path: Path
) -> None:
    out = tmp_path / "frames.log"
    assert main(["export", str(recorded.path), "--format", "candump", "-o", str(out)]) == 0
    back = list(can.LogReader(out))
    assert len(back) == len(recorded.frames)
    for a, b in zip(recorded.frames, back):
        assert _same_frame(a, b), (a, b)
        assert b.timestamp == pytest.approx(a.timestamp, abs=1e-6)  # candump keeps microseconds


@pytest.mark.parametrize("fmt, suffix", [("blf", ".blf"), ("asc", ".asc")])
def test_export_blf_and_asc_read_back(
    recorded: RecordedSession, tmp_path: Path, fmt: str, suffix: str
) -> None:
    out = tmp_path / f"frames{suffix}"
    assert main(["export", str(recorded.path), "--format", fmt, "-o", str(out)]) == 0
    back = [m for m in can.LogReader(out) if not m.is_error_frame]
    assert len(back) == len(recorded.frames)
    assert [m.arbitration_id for m in back] == [m.arbitration_id for m in recorded.frames]
    assert [bytes(m.data) for m in back] == [bytes(m.data) for m in recorded.frames]


def test_export_csv_holds_the_decoded_samples(recorded: RecordedSession, tmp_path: Path) -> None:
    out = tmp_path / "samples.csv"
    assert main(["export", str(recorded.path), "--format", "csv", "-o", str(out)]) == 0
    with open(out, newline="") as f:
        rows = list(csv.DictReader(f))
    per_device: dict[str, list[dict[str, str]]] = {}
    for row in rows:
        per_device.setdefault(row["device"], []).append(row)
    assert {d: len(r) for d, r in per_device.items()} == recorded.samples
    with open_recording(recorded.path) as rec:
        first_dyn = next(rec.messages("/devices/dynamometer"))[1]
    row = per_device["dynamometer"][0]
    assert float(row["fz_N"]) == first_dyn["fz_N"]
    assert float(row["t_s"]) == first_dyn["t_s"]


def test_every_message_validates_against_its_channel_schema(recorded: RecordedSession) -> None:
    jsonschema = pytest.importorskip("jsonschema")
    with open_recording(recorded.path) as rec:
        topics = [t for t in rec.channels if t != RAW_TOPIC]
        assert len(topics) >= 9
        for topic in topics:
            schema = rec.schema(topic)
            jsonschema.Draft202012Validator.check_schema(schema)
            validator = jsonschema.Draft202012Validator(schema)
            n = 0
            for _, message in rec.messages(topic):
                validator.validate(message)
                n += 1
            assert n == rec.channels[topic].messages
            if topic.startswith("/devices/"):
                props = schema["properties"]
                assert props["t_s"]["unit"] == "s"
                assert all(
                    "unit" in p
                    for name, p in props.items()
                    if name.endswith(("_N", "_Nm", "_m", "_rad_s"))
                )


def test_a_wrong_message_fails_validation(recorded: RecordedSession) -> None:
    """The schemas are strict enough to catch a sample of the wrong shape."""
    jsonschema = pytest.importorskip("jsonschema")
    with open_recording(recorded.path) as rec:
        schema = rec.schema("/devices/dynamometer")
        _, message = next(rec.messages("/devices/dynamometer"))
    message["fz_N"] = "heavy"
    with pytest.raises(jsonschema.ValidationError):
        jsonschema.validate(message, schema)
    message["fz_N"] = None  # no value is left out, never null
    with pytest.raises(jsonschema.ValidationError):
        jsonschema.validate(message, schema)
    del message["fz_N"], message["counter"]
    with pytest.raises(jsonschema.ValidationError):
        jsonschema.validate(message, schema)


def test_metadata_and_attachments_are_the_files_used(recorded: RecordedSession) -> None:
    with open_recording(recorded.path) as rec:
        meta = rec.metadata()
        files = rec.attachments()
    assert meta["session"]["bit"] == "test bit" and meta["session"]["rock"] == "test rock"
    assert meta["session"]["bus"] == "sim" and meta["session"]["host"]
    assert meta["software"]["version"] and meta["software"]["git_commit"]
    assert meta["rig"]["rig"] == "aberdeen-ddrig"
    assert int(meta["recorder"]["frames"]) == len(recorded.frames)
    assert files["aberdeen.dbc"] == (ROOT / "config" / "aberdeen.dbc").read_bytes()
    assert files["rig.yaml"] == (ROOT / "config" / "rig.yaml").read_bytes()


def test_events_and_steps_in_order(recorded: RecordedSession) -> None:
    with open_recording(recorded.path) as rec:
        kinds = [e["kind"] for _, e in rec.messages("/events")]
        steps = [s for _, s in rec.messages("/results/steps")]
    assert kinds == [e["kind"] for e in recorded.events]
    assert [s["speed_cmd_rpm"] for s in steps] == [s["speed_cmd_rpm"] for s in recorded.steps]
    for got, sent in zip(steps, recorded.steps):
        for key, value in sent.items():
            if isinstance(value, float) and math.isnan(value):
                assert key not in got  # no value: left out, not null
            else:
                assert got[key] == value


# -- bad input ------------------------------------------------------------------------------
def _fails_cleanly(capsys: pytest.CaptureFixture[str], argv: list[str], *needles: str) -> str:
    capsys.readouterr()
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err and err.count("\n") == 1, err
    for needle in needles:
        assert needle in err, err
    return err


def test_not_an_mcap_file(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bad = tmp_path / "notes.mcap"
    bad.write_text("operator notes, not a recording\n")
    for argv in (
        ["info", str(bad)],
        ["replay", str(bad), "--rrd", str(tmp_path / "x.rrd")],
        ["export", str(bad), "--format", "candump", "-o", str(tmp_path / "x.log")],
        ["recover", str(bad), "-o", str(tmp_path / "y.mcap")],
    ):
        _fails_cleanly(capsys, argv, str(bad), "not an MCAP file")
    empty = tmp_path / "empty.mcap"
    empty.write_bytes(b"")
    _fails_cleanly(capsys, ["info", str(empty)], "not an MCAP file")
    _fails_cleanly(capsys, ["info", str(tmp_path / "missing.mcap")], "cannot open")


def test_truncated_file_points_to_recover(
    recorded: RecordedSession, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    data = recorded.path.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) // 2])
    _fails_cleanly(capsys, ["info", str(cut)], "truncated", "rig recover")
    _fails_cleanly(capsys, ["replay", str(cut), "--rrd", str(tmp_path / "x.rrd")], "truncated")


def test_missing_and_foreign_channels(
    recorded: RecordedSession, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    with open_recording(recorded.path) as rec:
        with pytest.raises(RecordingError, match="no channel '/devices/nope'"):
            list(rec.messages("/devices/nope"))
        with pytest.raises(RecordingError, match="expected 'json' messages"):
            list(rec.messages(RAW_TOPIC))
    _fails_cleanly(
        capsys,
        [
            "export",
            str(recorded.path),
            "--format",
            "csv",
            "--device",
            "nope",
            "-o",
            str(tmp_path / "x.csv"),
        ],
        "no channel /devices/nope",
    )


def _foreign_mcap(
    path: Path, raw_struct: str = "<dIBB8s", raw_name: str = "aberdeen.CanFrameBatch.v1"
) -> None:
    from mcap.writer import Writer

    with open(path, "wb") as f:
        w = Writer(f)
        w.start()
        schema = w.register_schema(
            raw_name,
            "x-aberdeen-struct",
            json.dumps({"struct": raw_struct, "record_size": 22}).encode(),
        )
        ch = w.register_channel(RAW_TOPIC, "x-aberdeen-can-frames", schema)
        w.add_message(ch, 0, bytes(22 * 3), 0)
        other = w.register_schema("std_msgs/String", "ros2msg", b"string data")
        ch2 = w.register_channel("/chatter", "cdr", other)
        w.add_message(ch2, 0, b"\x00\x01\x00\x00", 0)
        w.finish()


def test_schema_mismatch_is_one_clear_message(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    odd = tmp_path / "odd.mcap"
    _foreign_mcap(odd, raw_struct="<dIBB64s")
    _fails_cleanly(
        capsys,
        ["export", str(odd), "--format", "candump", "-o", str(tmp_path / "x.log")],
        "schema mismatch",
    )
    _fails_cleanly(capsys, ["info", str(odd)], "schema mismatch")
    foreign = tmp_path / "foreign.mcap"
    _foreign_mcap(foreign, raw_name="someone.Else")
    _fails_cleanly(
        capsys,
        ["replay", str(foreign), "--to-bus", "virtual:schema-test"],
        "expected schema 'aberdeen_msgs/msg/CanFrameBatch' (ros2msg) with encoding 'cdr', or an "
        "older 'aberdeen.CanFrameBatch.v1' or 'aberdeen.CanFrameBatch.v2'",
    )
    with open_recording(foreign) as rec:
        with pytest.raises(RecordingError, match="/chatter: expected 'json' messages"):
            list(rec.messages("/chatter"))


def test_recorder_refuses_work_after_close(tmp_path: Path) -> None:
    from rig.recording.writer import Recorder

    rec = Recorder(tmp_path / "r.mcap")
    rec.close()
    rec.close()  # idempotent
    with pytest.raises(RecordingError, match="already closed"):
        rec.event("operator_note", 0.0, text="late")


def test_flags_survive_the_round_trip(tmp_path: Path) -> None:
    """Extended, remote, error and short frames come back as they went in."""
    from rig.recording.writer import Recorder

    frames = [
        can.Message(timestamp=1.0, arbitration_id=0x1ABCDE, is_extended_id=True, data=b"\x01\x02"),
        can.Message(
            timestamp=1.5, arbitration_id=0x123, is_extended_id=False, is_remote_frame=True, dlc=4
        ),
        can.Message(timestamp=2.0, arbitration_id=0x0, is_error_frame=True, data=b"\x00" * 8),
        can.Message(
            timestamp=2.5, arbitration_id=0x7FF, is_extended_id=False, data=b"", is_rx=False
        ),
    ]
    with Recorder(tmp_path / "flags.mcap") as rec:
        for m in frames:
            rec.on_message_received(m)
    with open_recording(tmp_path / "flags.mcap") as reader:
        back = list(reader.frames())
    assert len(back) == len(frames)
    for a, b in zip(frames, back):
        assert _same_frame(a, b) and a.timestamp == b.timestamp and a.is_rx == b.is_rx
    assert FRAME_FLAGS["is_extended_id"] == 1


def test_export_a_time_window(recorded: RecordedSession, tmp_path: Path) -> None:
    """--from/--to are seconds from the start of the recording."""
    out = tmp_path / "window.log"
    argv = ["export", str(recorded.path), "--format", "candump", "-o", str(out)]
    assert main([*argv, "--from", "1.0", "--to", "2.0"]) == 0
    with open_recording(recorded.path) as rec:
        t0 = rec.time_range_ns()[0] / 1e9
    expected = [m for m in recorded.frames if t0 + 1.0 <= m.timestamp <= t0 + 2.0]
    back = list(can.LogReader(out))
    assert len(back) == len(expected) > 1000
    assert all(_same_frame(a, b) for a, b in zip(expected, back))
