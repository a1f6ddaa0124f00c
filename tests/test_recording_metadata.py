"""One metadata shape: every command that records a session (rig record, rig run tob, the
constant-speed study) opens its recorder through record_session, and the ``rig`` record of
each recording validates against RIG_METADATA_SCHEMA."""

from __future__ import annotations

import json
from pathlib import Path

import jsonschema
import pytest
import yaml

from rig.cli import main
from rig.recording.metadata import RIG_METADATA_SCHEMA
from rig.recording.reader import open_recording

ROOT = Path(__file__).resolve().parents[1]


def _check(path: Path, mode: str) -> dict:
    with open_recording(path) as rec:
        meta = rec.metadata()
        attachments = rec.attachments()
    jsonschema.validate(meta["rig"], RIG_METADATA_SCHEMA)
    assert meta["rig"]["mode"] == mode
    assert json.loads(meta["rig"]["devices"])
    assert {"rig.yaml", "aberdeen.dbc", "sim.yaml"} <= set(attachments)
    plant = yaml.safe_load(attachments["sim.yaml"])
    assert json.loads(meta["rig"]["blade_spacing_deg"]) == plant["bit"]["blade_spacing_deg"]
    assert meta["session"]["mode"] == mode and meta["software"]["package"] == "aberdeen-rig"
    return meta


def test_the_schema_refuses_another_shape():
    with pytest.raises(jsonschema.ValidationError):
        jsonschema.validate({"name": "aberdeen", "config": "x", "bus": "sim"},
                            RIG_METADATA_SCHEMA)


def test_rig_record(tmp_path):
    out = tmp_path / "r.mcap"
    assert main(["record", "--bus", "sim", "--duration", "0.5", "--out", str(out)]) == 0
    _check(out, "accelerated")


def test_rig_run_tob(tmp_path):
    from rig.commands.run import TobRunOptions, run_tob

    doc = yaml.safe_load((ROOT / "config" / "protocols" / "tob-quick.yaml").read_text())
    doc.update(stacks={"n_disks": [0]}, speeds_rpm=[20.0])
    protocol = tmp_path / "one.yaml"
    protocol.write_text(yaml.safe_dump(doc, sort_keys=False))
    outcome = run_tob(TobRunOptions(protocol=str(protocol), out=str(tmp_path / "rec"),
                                    live=False, keyboard=False, quiet=True))
    meta = _check(outcome.recording, "accelerated")
    assert meta["protocol"]["plan"] == "tob" and meta["session"]["session_id"]


def test_the_constant_speed_study(tmp_path):
    from rig.run.constant_speed import record_constant_speed_steps

    out = tmp_path / "c.mcap"
    record_constant_speed_steps(out, [60.0, 80.0, 70.0, 80.0, 70.0], stacks=[0],
                                speeds_rpm=[30.0], settle_s=0.5, window_s=0.5)
    meta = _check(out, "accelerated")
    assert json.loads(meta["rig"]["blade_spacing_deg"]) == [60.0, 80.0, 70.0, 80.0, 70.0]
