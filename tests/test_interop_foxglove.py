"""Foxglove / Lichtblick show every channel of our recordings, the raw CAN batches included.

The checker (:mod:`tests.foxglove_schema`) is a port of Lichtblick's (the open-source line of
Foxglove Studio) channel parser, ``packages/mcap-support/src/parseJsonSchema.ts`` and
``parseChannel.ts`` (Lichtblick-Suite/lichtblick at 9554e1e4). It fails on any channel they
would skip. It runs on the shipped sample (``recordings/sample/``) and on a fresh
``rig run tob`` recording: no channel is skipped. The raw ``/can/raw`` batches (the compact
default, one message per up to 1,024 frames) are a ROS 2 message in CDR
(``aberdeen_msgs/msg/CanFrameBatch``, decoded independently in tests/test_interop_raw_cdr.py);
``rig export --format mcap-frames`` writes one ``can_msgs/msg/Frame`` per frame
(tests/test_interop_frames.py).
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from mcap.writer import Writer

from rig.recording.format import DEVICE_TOPIC_PREFIX, RAW_SCHEMA_NAME, RAW_TOPIC
from tests.foxglove_schema import FoxgloveReport, foxglove_report
from tests.interop_support import SAMPLE, run_tob


@pytest.fixture(scope="module")
def fresh_tob(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return run_tob(tmp_path_factory.mktemp("tob"))


def _report_of(tmp_path: Path, schemas: dict[str, tuple[str, dict]]) -> FoxgloveReport:
    """The report of a real MCAP file (the mcap Writer) with one JSON channel per topic."""
    path = tmp_path / "f.mcap"
    with open(path, "wb") as f:
        writer = Writer(f)
        writer.start()
        for topic, (name, schema) in schemas.items():
            sid = writer.register_schema(name, "jsonschema", json.dumps(schema).encode())
            writer.register_channel(topic, "json", sid)
        writer.finish()
    return foxglove_report(path)


def _obj(**props: dict) -> dict:
    return {"type": "object", "properties": props}


def test_the_checker_skips_what_lichtblick_skips(tmp_path: Path) -> None:
    """The rules of parseJsonSchema.ts: one type string per property, nested objects, arrays
    of simple items, oneOf only of numeric consts."""
    report = _report_of(tmp_path, {
        "/ok": ("a.Ok", _obj(x={"type": "number"}, n={"type": "integer"}, b={"type": "boolean"},
                             s={"type": "string"}, raw={"type": "string",
                                                        "contentEncoding": "base64"},
                             nested=_obj(y={"type": "number"}),
                             xs={"type": "array", "items": {"type": "number"}},
                             kind={"oneOf": [{"const": 0, "title": "A"},
                                             {"const": 1, "title": "B"}]})),
        "/nullable": ("a.Nullable", _obj(x={"type": ["number", "null"]})),
        "/null": ("a.Null", _obj(x={"type": "null"})),
        "/untyped": ("a.Untyped", _obj(x={"description": "no type"})),
        "/deep": ("a.Deep", _obj(inner=_obj(x={"type": ["number", "null"]}))),
        "/array": ("a.Array", _obj(xs={"type": "array", "items": {"type": ["number", "null"]}})),
        "/oneof": ("a.OneOf", _obj(k={"oneOf": [{"const": "a"}, {"const": "b"}]})),
        "/root": ("a.Root", {"type": "array", "items": {"type": "number"}}),
        "/hex": ("a.Hex", _obj(raw={"type": "string", "contentEncoding": "base16"})),
    })
    assert set(report.shown) == {"/ok"}
    assert set(report.skipped) == {"/nullable", "/null", "/untyped", "/deep", "/array",
                                   "/oneof", "/root", "/hex"}
    assert 'Unsupported type ["number", "null"] for x' in report.skipped["/nullable"]
    assert "for inner.x" in report.skipped["/deep"]


def test_the_checker_finds_one_schema_name_with_two_shapes(tmp_path: Path) -> None:
    report = _report_of(tmp_path, {
        "/devices/a": ("aberdeen.Sample", _obj(x={"type": "number"})),
        "/devices/b": ("aberdeen.Sample", _obj(y={"type": "number"})),
    })
    assert report.collisions == {"aberdeen.Sample": ["/devices/a", "/devices/b"]}


def test_the_checker_skips_the_old_raw_batches(tmp_path: Path) -> None:
    """v1/v2 raw batches (a custom encoding) are what Lichtblick skips; v3 (CDR) it reads."""
    path = tmp_path / "raw.mcap"
    with open(path, "wb") as f:
        writer = Writer(f)
        writer.start()
        old = writer.register_schema("aberdeen.CanFrameBatch.v2", "x-aberdeen-struct", b"{}")
        writer.register_channel("/old", "x-aberdeen-can-frames", old)
        new = writer.register_schema(RAW_SCHEMA_NAME, "ros2msg", b"float64[] timestamp")
        writer.register_channel("/new", "cdr", new)
        writer.finish()
    report = foxglove_report(path)
    assert "Unsupported encoding x-aberdeen-can-frames" in report.skipped["/old"]
    assert set(report.shown) == {"/new"}


def _assert_every_channel_shown(path: Path) -> None:
    report = foxglove_report(path)
    assert not report.skipped, report.skipped  # no channel skipped, /can/raw included
    assert report.shown[RAW_TOPIC] == RAW_SCHEMA_NAME
    assert not report.collisions, report.collisions
    devices = {t: n for t, n in report.shown.items() if t.startswith(DEVICE_TOPIC_PREFIX)}
    assert len(devices) >= 7
    assert len(set(devices.values())) == len(devices), devices  # each device its own name
    assert {"/events", "/results/steps"} <= set(report.shown)


def test_the_shipped_sample_passes() -> None:
    _assert_every_channel_shown(SAMPLE)


def test_a_fresh_tob_recording_passes(fresh_tob: Path) -> None:
    _assert_every_channel_shown(fresh_tob)
