"""The bitrate of rig.yaml and the options of a bus spec reach ``can.Bus`` for every adapter
python-can drives (PCAN, Kvaser, Vector, slcan, gs_usb) and for SocketCAN (whose bitrate the
OS sets, so none is passed)."""

from __future__ import annotations

import uuid

import can
import pytest

import rig.session.bus as busmod
from rig.errors import BusError
from rig.session.bus import open_bus, parse_bus_spec


@pytest.fixture
def captured(monkeypatch):
    calls: list[dict] = []
    real_bus = can.Bus

    def fake_bus(**kwargs):
        calls.append(kwargs)
        return real_bus(interface="virtual", channel=f"opt-{uuid.uuid4().hex[:8]}",
                       ignore_config=True)

    monkeypatch.setattr(busmod.can, "Bus", fake_bus)
    return calls


@pytest.mark.parametrize("spec, expected", [
    ("pcan:PCAN_USBBUS1", {"interface": "pcan", "channel": "PCAN_USBBUS1", "bitrate": 500000}),
    ("kvaser:0", {"interface": "kvaser", "channel": "0", "bitrate": 500000}),
    ("vector:0?app_name=CANalyzer", {"interface": "vector", "channel": "0", "bitrate": 500000,
                                     "app_name": "CANalyzer"}),
    ("slcan:/dev/ttyACM0?tty_baudrate=115200", {"interface": "slcan", "channel": "/dev/ttyACM0",
                                                "bitrate": 500000, "tty_baudrate": 115200}),
    ("gs_usb:can0?index=0", {"interface": "gs_usb", "channel": "can0", "bitrate": 500000,
                             "index": 0}),
    ("socketcan:can0?fd=true", {"interface": "socketcan", "channel": "can0", "fd": True}),
])
def test_bitrate_and_options_reach_can_bus(captured, spec, expected):
    bus = open_bus(spec, bitrate_bps=500000)
    bus.shutdown()
    (kwargs,) = captured
    assert kwargs == {**expected, "ignore_config": True}


def test_the_spec_wins_over_the_config_and_the_config_over_the_bitrate(captured):
    open_bus("pcan:PCAN_USBBUS1?bitrate=250000", bitrate_bps=1000000,
             options={"bitrate": 125000, "fd": False}).shutdown()
    assert captured[0]["bitrate"] == 250000 and captured[0]["fd"] is False


def test_a_session_passes_the_rig_configs_bitrate(captured, rig_config):
    from rig.session.core import Session

    with Session("kvaser:0", config=rig_config, control=False):
        pass
    assert captured[0]["bitrate"] == rig_config.bitrate_bps
    assert captured[0]["interface"] == "kvaser"


@pytest.mark.parametrize("spec", ["pcan:X?bitrate", "pcan:X?=3", "pcan:X?a b=1"])
def test_a_bad_option_is_one_line(spec):
    with pytest.raises(BusError, match="expected KEY=VALUE"):
        parse_bus_spec(spec)


def test_the_spec_round_trips():
    spec = "slcan:/dev/ttyACM0?tty_baudrate=115200&fd=true"
    assert str(parse_bus_spec(spec)) == spec


def test_rig_yaml_bus_options_reach_can_bus(captured, tmp_path):
    import shutil

    import yaml

    from rig.config.paths import CONFIG_DIR
    from rig.config.rig import load_rig_config
    from rig.session.core import Session

    doc = yaml.safe_load((CONFIG_DIR / "rig.yaml").read_text())
    doc["bus"]["options"] = {"app_name": "RigLab", "fd": False}
    shutil.copy(CONFIG_DIR / "aberdeen.dbc", tmp_path / doc["dbc"].split("/")[-1])
    doc["dbc"] = doc["dbc"].split("/")[-1]
    (tmp_path / "rig.yaml").write_text(yaml.safe_dump(doc))
    config = load_rig_config(tmp_path / "rig.yaml")
    with Session("vector:0", config=config, control=False):
        pass
    assert captured[0]["app_name"] == "RigLab" and captured[0]["fd"] is False
    assert captured[0]["bitrate"] == doc["bus"]["bitrate_bps"]
