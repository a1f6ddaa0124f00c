"""config/sim.yaml loading: defaults load, bad values name the file, line, key, expected and found."""

from __future__ import annotations

import copy
from pathlib import Path
from typing import Any

import pytest
import yaml

from rig.config.paths import DEFAULT_SIM_CONFIG
from rig.config.rig import parse_rig_config
from rig.config.sim import load_plant_config
from rig.errors import ConfigError
from sim.errors import ConfigError as SimConfigError
from sim.rig import PlantParams, RigCalibration


def test_default_plant_config_loads_and_documents_the_characteristic() -> None:
    raw = load_plant_config()
    params = PlantParams.from_config(raw)
    assert params.wear_flat_capacity_N == pytest.approx(1100.0, rel=1e-6)
    assert len(params.blade_spacing_rad) == 5
    assert not params.flexible
    assert "ASSUMPTION" in DEFAULT_SIM_CONFIG.read_text()


@pytest.mark.parametrize("key, value, expected", [
    ("bit.blade_spacing_deg", [66, 78, 70, 74, 62], "angles summing to 360 deg"),
    ("bit.blade_spacing_deg[2]", [66, 78, -70, 74, 212], "an angle > 0"),
    ("shaft.kind", "wobbly", "one of 'rigid' or 'flexible'"),
    ("motor.inertia_kg_m2", 0.0, "a number > 0"),
    ("rock.heterogeneity", 0.9, "a number <= 0.5"),
    ("bit.profile_cells", 1000, "a power of two"),
    ("time.tick_s", 0.002, "0.001"),
    ("motor.max_torque_Nm", "lots", "a number"),
])
def test_bad_plant_values(tmp_path: Path, key: str, value: Any, expected: str) -> None:
    raw = yaml.safe_load(DEFAULT_SIM_CONFIG.read_text())
    node = raw
    *parents, leaf = key.split("[")[0].split(".")
    for part in parents:
        node = node[part]
    node[leaf] = value
    path = tmp_path / "sim.yaml"
    path.write_text(yaml.safe_dump(raw))
    with pytest.raises(ConfigError) as err:
        load_plant_config(path)
    assert err.value.key == key and expected in err.value.expected
    assert f"{path}:{err.value.line}: {key}: " in str(err.value)
    if not isinstance(value, list):
        assert repr(value) in str(err.value)


def test_missing_key_and_unreadable_file(tmp_path: Path) -> None:
    raw = yaml.safe_load(DEFAULT_SIM_CONFIG.read_text())
    del raw["rock"]["friction_coefficient"]
    path = tmp_path / "sim.yaml"
    path.write_text(yaml.safe_dump(raw))
    with pytest.raises(ConfigError, match="rock.friction_coefficient: expected a value"):
        load_plant_config(path)
    with pytest.raises(ConfigError, match="a readable YAML file"):
        load_plant_config(tmp_path / "nope.yaml")
    path.write_text("a: [")
    with pytest.raises(ConfigError, match="valid YAML"):
        load_plant_config(path)


def test_bad_plant_faults_list(tmp_path: Path) -> None:
    raw = yaml.safe_load(DEFAULT_SIM_CONFIG.read_text())
    raw["faults"] = [{"name": "meteor", "at_s": 1.0}]
    path = tmp_path / "sim.yaml"
    path.write_text(yaml.safe_dump(raw))
    with pytest.raises(ConfigError, match=r"faults\[0\].name: expected one of"):
        load_plant_config(path)
    with pytest.raises(SimConfigError, match=r"faults\[0\].name: expected one of"):
        from sim.rig.node import SimulatedRig

        SimulatedRig(None, _db(), _rig(), plant_config=raw)


def _db() -> Any:
    from rig.config.rig import load_dbc

    return load_dbc(Path(__file__).resolve().parents[1] / "config" / "aberdeen.dbc")


def _rig() -> dict[str, Any]:
    return yaml.safe_load((Path(__file__).resolve().parents[1] / "config" / "rig.yaml").read_text())


def test_rig_calibration_errors(rig_config: Any, rig_raw: dict[str, Any]) -> None:
    # the rig config model checks what the simulator's calibration needs (sim does not again)
    raw = copy.deepcopy(rig_raw)
    raw["calibration"]["dynamometer"]["fz_pC_per_N"] = 0.0
    with pytest.raises(ConfigError, match="calibration.dynamometer.fz_pC_per_N: expected a nonzero"):
        parse_rig_config(raw, rig_config.path)
    raw = copy.deepcopy(rig_raw)
    raw["wob"]["disks_N"] = [167.5, -1]
    with pytest.raises(ConfigError, match=r"wob.disks_N\[1\]"):
        parse_rig_config(raw, rig_config.path)
    cal = RigCalibration.from_rig_config(rig_raw)
    assert cal.stack_weight_N(8) == pytest.approx(2190.0)
