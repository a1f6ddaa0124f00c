"""rig.yaml and DBC loading: the real files load; every kind of bad value names file and key."""

from __future__ import annotations

import copy
import math
import shutil
from pathlib import Path
from typing import Any

import pytest
import yaml

from rig.config.rig import load_dbc, load_rig_config, parse_rig_config
from rig.errors import ConfigError
from tests.conftest import CONFIG_DIR


def test_default_config_loads(rig_config):
    assert rig_config.path.name == "rig.yaml"
    assert rig_config.limits.speed_rpm.min == 0.5
    assert rig_config.limits.speed_rpm.max == 1370.0
    assert rig_config.bitrate_bps == 1_000_000
    assert set(rig_config.devices) == {"motor", "dynamometer", "top_encoder", "bottom_encoder",
                                       "eddy_probes", "lvdt", "load_cell"}
    assert rig_config.devices["dynamometer"].frames == ("DYN_FXY", "DYN_FZMZ")
    assert rig_config.raw["limits"]["tob_Nm"] == rig_config.limits.tob_Nm
    assert load_rig_config().path == rig_config.path  # default path is config/rig.yaml


def test_wob_for_stack(rig_config):
    disks = rig_config.raw["wob"]["disks_N"]
    bha = rig_config.raw["wob"]["bha_weight_N"]
    assert rig_config.wob_for_stack_N(0) == bha
    for n in range(len(disks) + 1):
        assert rig_config.wob_for_stack_N(n) == pytest.approx(bha + sum(disks[:n]))
    with pytest.raises(ValueError):
        rig_config.wob_for_stack_N(len(disks) + 1)
    with pytest.raises(ValueError):
        rig_config.wob_for_stack_N(-1)
    with pytest.raises(ValueError):
        rig_config.wob_for_stack_N(2.0)  # type: ignore[arg-type]


def test_dbc_loads_strict(db, rig_config):
    assert load_dbc(rig_config.dbc_path) is db  # cached
    assert db.get_message_by_name("DYN_FZMZ").cycle_time == 1


def _set(tree: dict[str, Any], dotted: str, value: Any) -> None:
    *parents, last = dotted.split(".")
    node = tree
    for key in parents:
        node = node[key]
    if value is _DELETE:
        del node[last]
    else:
        node[last] = value


_DELETE = object()

BAD_VALUES = [
    ("limits.speed_rpm.max", "fast", "a number"),
    ("limits.speed_rpm.max", 0.1, "> min (0.5)"),
    ("limits.speed_rpm.min", 0.0, "> 0"),
    ("limits.speed_rpm.min", -1.0, ">= 0"),
    ("limits.speed_rpm", [0.5, 1370], "a mapping"),
    ("limits.acceleration_rpm_per_s", -5.0, "> 0"),
    ("limits.acceleration_rpm_per_s", math.inf, "finite"),
    ("limits.heartbeat_timeout_s", True, "a number"),
    ("limits.wob_N.max", _DELETE, "key missing"),
    ("limits.spindle_travel_m.max", -0.1, ">= 0"),
    ("calibration.dynamometer.fz_pC_per_N", 0.0, "nonzero"),
    ("calibration.dynamometer.mz_pC_per_Nm", _DELETE, "key missing"),
    ("calibration.top_encoder.counts_per_rev", 1000.5, "an integer"),
    ("calibration.lvdt.gain_m_per_V", "x", "a number"),
    ("calibration.eddy_probes", None, "a mapping"),
    ("devices.lvdt.frames", [], "non-empty list"),
    ("devices.lvdt.frames", ["NO_SUCH_FRAME"], "a message of aberdeen.dbc"),
    ("devices.spaceship", {"frames": ["LVDT"]}, "one of"),
    ("devices.motor.command", 5, "a string"),
    ("stale_periods", 0, "integer >= 1"),
    ("bus.spec", "vcan0", "INTERFACE:CHANNEL"),
    ("bus.bitrate_bps", "1M", "an integer"),
    ("dbc", "missing.dbc", "an existing DBC file"),
    ("wob.disks_N", [], "non-empty list"),
    ("wob.disks_N", [167.5, -1.0], "> 0"),
    ("wob.bha_weight_N", _DELETE, "key missing"),
    ("rig", "", "non-empty string"),
]


@pytest.mark.parametrize(("key", "value", "expected"), BAD_VALUES,
                         ids=[f"{k}={v!r}"[:40] for k, v, _ in BAD_VALUES])
def test_bad_values_name_file_key_expected_found(tmp_path, rig_config, key, value, expected):
    raw = copy.deepcopy(rig_config.raw)
    _set(raw, key, value)
    shutil.copy(CONFIG_DIR / "aberdeen.dbc", tmp_path / "aberdeen.dbc")
    path = tmp_path / "rig.yaml"
    path.write_text(yaml.safe_dump(raw), encoding="utf-8")
    with pytest.raises(ConfigError) as info:
        load_rig_config(path)
    err = info.value
    assert err.file == str(path)
    wanted_key = key.rsplit(".", 1)[0] if key == "devices.spaceship" else key
    assert err.key.startswith(wanted_key), err
    assert expected in err.expected, err
    assert str(path) in str(err) and err.key in str(err)
    assert "\n" not in str(err)


def test_not_yaml_and_missing_file(tmp_path):
    bad = tmp_path / "rig.yaml"
    bad.write_text("limits: [unclosed\n", encoding="utf-8")
    with pytest.raises(ConfigError, match="valid YAML"):
        load_rig_config(bad)
    with pytest.raises(ConfigError, match="readable"):
        load_rig_config(tmp_path / "nope.yaml")
    with pytest.raises(ConfigError, match="a mapping"):
        parse_rig_config([1, 2], tmp_path / "x.yaml")


def test_bad_dbc(tmp_path):
    text = (CONFIG_DIR / "aberdeen.dbc").read_text()
    # two signals on the same bits: strict loading refuses it
    broken = text.replace(" SG_ Lvdt_Status : 24|4@1+", " SG_ Lvdt_Status : 20|4@1+")
    path = tmp_path / "broken.dbc"
    path.write_text(broken)
    with pytest.raises(ConfigError) as info:
        load_dbc(path)
    assert info.value.file == str(path.resolve())
    assert "strict" in info.value.expected
    with pytest.raises(ConfigError, match="readable"):
        load_dbc(tmp_path / "none.dbc")


def test_dbc_path_is_relative_to_the_config(tmp_path, rig_config):
    sub = tmp_path / "elsewhere"
    sub.mkdir()
    shutil.copy(CONFIG_DIR / "aberdeen.dbc", sub / "bus.dbc")
    raw = copy.deepcopy(rig_config.raw)
    raw["dbc"] = "elsewhere/bus.dbc"
    path = tmp_path / "rig.yaml"
    path.write_text(yaml.safe_dump(raw))
    assert load_rig_config(path).dbc_path == (sub / "bus.dbc").resolve()
    assert isinstance(Path(load_rig_config(path).dbc_path), Path)
