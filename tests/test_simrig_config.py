"""config/sim.yaml loading: defaults load, bad values name the file, key, expected and found."""

from __future__ import annotations

import copy
from pathlib import Path
from typing import Any

import pytest
import yaml

from sim.errors import ConfigError
from sim.rig import PlantParams, RigCalibration, load_plant_config
from sim.rig.config import DEFAULT_PLANT_PATH


def test_default_plant_config_loads_and_documents_the_characteristic() -> None:
    raw = load_plant_config()
    params = PlantParams.from_config(raw)
    assert params.wear_flat_capacity_N == pytest.approx(1100.0, rel=1e-6)
    assert len(params.blade_spacing_rad) == 5
    assert not params.flexible
    assert "ASSUMPTION" in DEFAULT_PLANT_PATH.read_text()


@pytest.mark.parametrize("key, value, expected", [
    ("bit.blade_spacing_deg", [66, 78, 70, 74, 62], "angles summing to 360 deg"),
    ("bit.blade_spacing_deg", [66, 78, -70, 74, 212], "a list of positive angles"),
    ("shaft.kind", "wobbly", "one of rigid, flexible"),
    ("motor.inertia_kg_m2", 0.0, "a number > 0"),
    ("rock.heterogeneity", 0.9, "a number <= 0.5"),
    ("bit.profile_cells", 1000, "a power of two"),
    ("time.tick_s", 0.002, "0.001"),
    ("motor.max_torque_Nm", "lots", "a finite number"),
])
def test_bad_plant_values(tmp_path: Path, key: str, value: Any, expected: str) -> None:
    raw = yaml.safe_load(DEFAULT_PLANT_PATH.read_text())
    node = raw
    *parents, leaf = key.split(".")
    for part in parents:
        node = node[part]
    node[leaf] = value
    path = tmp_path / "sim.yaml"
    path.write_text(yaml.safe_dump(raw))
    with pytest.raises(ConfigError) as err:
        load_plant_config(path)
    assert err.value.key == key and expected in err.value.expected
    assert str(path) in str(err.value) and repr(value) in str(err.value)


def test_missing_key_and_unreadable_file(tmp_path: Path) -> None:
    raw = yaml.safe_load(DEFAULT_PLANT_PATH.read_text())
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
    raw = yaml.safe_load(DEFAULT_PLANT_PATH.read_text())
    raw["faults"] = [{"name": "meteor", "at_s": 1.0}]
    with pytest.raises(ConfigError, match=r"faults\[0\].name: expected one of"):
        from sim.rig.node import SimulatedRig

        SimulatedRig(None, _db(), _rig(), plant_config=raw)


def _db() -> Any:
    from rig.config.rig import load_dbc

    return load_dbc(Path(__file__).resolve().parents[1] / "config" / "aberdeen.dbc")


def _rig() -> dict[str, Any]:
    return yaml.safe_load((Path(__file__).resolve().parents[1] / "config" / "rig.yaml").read_text())


def test_rig_calibration_errors(rig_raw: dict[str, Any]) -> None:
    raw = copy.deepcopy(rig_raw)
    raw["calibration"]["dynamometer"]["fz_pC_per_N"] = 0.0
    with pytest.raises(ConfigError, match="calibration.dynamometer.fz_pC_per_N: expected a non-zero"):
        RigCalibration.from_rig_config(raw)
    raw = copy.deepcopy(rig_raw)
    raw["wob"]["disks_N"] = [167.5, -1]
    with pytest.raises(ConfigError, match="wob.disks_N"):
        RigCalibration.from_rig_config(raw)
    cal = RigCalibration.from_rig_config(rig_raw)
    assert cal.stack_weight_N(8) == pytest.approx(2190.0)
