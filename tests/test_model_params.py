"""Model parameters: Table 1, the reconstructed scaling, conversions and validation."""

from __future__ import annotations

import math
from pathlib import Path

import pytest
import yaml

from rig.config.model import load_model
from rig.config.paths import DEFAULT_MODEL as DEFAULT_MODEL_PATH
from rig.errors import ConfigError
from sim.errors import ConfigError as SimConfigError
from sim.model.params import from_physical, parse_blade_angles_deg, to_physical

SEED_POINTS = [(7.336, 0.6417), (9.170, 1.401), (2.934, 1.099)]


def test_table1_dimensionless_values() -> None:
    p = load_model()
    assert p.M == pytest.approx(25000 + 28000 / 3, rel=1e-15)
    assert p.I == pytest.approx(83 + 97 / 3, rel=1e-15)
    m = p.dimensionless()
    # Table 1 prints 13.90 and 1.58 (13.894 and 1.5816 unrounded)
    assert m.psi == pytest.approx(13.90, abs=0.01)
    assert m.beta == pytest.approx(1.58, abs=0.005)
    assert m.zeta == 0.01 and m.kappa == 0.01
    assert m.n == 4 and m.is_uniform
    assert math.fsum(m.blade_angles_rad) == pytest.approx(2 * math.pi, abs=1e-14)
    # wear-flat terms recomputed independently from Table 1
    wf_N = 60e6 * 0.108 * 0.0012
    L = 2 * 940 / (0.108**2 * 60e6)
    assert m.wear_flat_force == pytest.approx(wf_N * p.I / (p.M * 940 * L), rel=1e-12)
    assert m.wear_flat_torque == pytest.approx(0.6 * 1.0 * 0.108 * wf_N / 2 / 940, rel=1e-12)


def test_scales() -> None:
    p = load_model()
    assert p.omega_t == pytest.approx(math.sqrt(940 / p.I))
    assert p.L == pytest.approx(2 * 940 / (0.108**2 * 60e6))
    assert p.Ct == pytest.approx(0.02 * math.sqrt(940 * p.I))


@pytest.mark.parametrize("omega0,v", SEED_POINTS)
def test_operating_point_round_trip(omega0: float, v: float) -> None:
    p = load_model()
    op = to_physical(p, omega0, v)
    for kwargs in (
        {"wob_kN": op.wob_kN},
        {"rop_m_per_h": op.rop_m_per_h},
        {"depth_of_cut_mm_per_rev": op.depth_of_cut_mm_per_rev},
    ):
        w, vv = from_physical(p, op.rpm, **kwargs)
        assert w == pytest.approx(omega0, rel=1e-12)
        assert vv == pytest.approx(v, rel=1e-12)


def test_operating_point_values() -> None:
    """The seed's first point is 200 rpm; depth per rev = ROP / rev rate; WOB = cutting + wear."""
    p = load_model()
    op = to_physical(p, 7.336, 0.6417)
    assert op.rpm == pytest.approx(200.0, abs=0.01)
    revs_per_h = op.rpm * 60
    assert op.depth_of_cut_mm_per_rev == pytest.approx(op.rop_m_per_h / revs_per_h * 1e3, rel=1e-12)
    d_m = op.depth_of_cut_mm_per_rev * 1e-3
    assert op.wob_kN * 1e3 == pytest.approx(0.6 * 0.108 * 60e6 * d_m + 60e6 * 0.108 * 0.0012)


def test_with_blades() -> None:
    m = load_model().dimensionless()
    non = m.with_blades([60, 80, 70, 75, 75])
    assert non.n == 5 and not non.is_uniform
    assert non.beta == m.beta
    assert m.with_blades(4) == m
    assert m.with_blades([90, 90, 90, 90]) == m


def _write(tmp_path: Path, mutate) -> Path:  # type: ignore[no-untyped-def]
    doc = yaml.safe_load(DEFAULT_MODEL_PATH.read_text())
    mutate(doc["parameters"])
    path = tmp_path / "model.yaml"
    path.write_text(yaml.safe_dump(doc))
    return path


@pytest.mark.parametrize(
    "key,value",
    [
        ("axial_stiffness_N_per_m", -1.0),
        ("torsional_stiffness_Nm_per_rad", 0.0),
        ("bha_mass_kg", "heavy"),
        ("bit_radius_m", 0),
        ("bha_inertia_kg_m2", -83.0),
        ("blades", 0),
        ("drill_pipe_lumped_fraction", "4/3"),
    ],
)
def test_bad_value_names_file_and_key(tmp_path: Path, key: str, value: object) -> None:
    def mutate(params: dict) -> None:  # type: ignore[type-arg]
        params[key]["value"] = value

    path = _write(tmp_path, mutate)
    with pytest.raises(ConfigError) as info:
        load_model(path)
    assert str(path) in str(info.value)
    assert key in info.value.key
    assert info.value.expected


@pytest.mark.parametrize("angles", [[90, 90, 90], [100, -10, 140, 130], [120, 120, "x"]])
def test_bad_blade_angles(tmp_path: Path, angles: list) -> None:  # type: ignore[type-arg]
    def mutate(params: dict) -> None:  # type: ignore[type-arg]
        del params["blades"]
        params["blade_angles_deg"] = {"value": angles, "note": "test"}

    path = _write(tmp_path, mutate)
    with pytest.raises(ConfigError) as info:
        load_model(path)
    assert str(path) in str(info.value) and "blade_angles_deg" in info.value.key


def test_blade_angles_from_file(tmp_path: Path) -> None:
    def mutate(params: dict) -> None:  # type: ignore[type-arg]
        del params["blades"]
        params["blade_angles_deg"] = {"value": [60, 80, 70, 75, 75], "note": "test"}

    p = load_model(_write(tmp_path, mutate))
    assert [round(math.degrees(a), 9) for a in p.blade_angles_rad] == [60, 80, 70, 75, 75]


def test_missing_key_and_missing_file(tmp_path: Path) -> None:
    path = _write(tmp_path, lambda params: params.pop("bit_radius_m"))
    with pytest.raises(ConfigError, match="bit_radius_m"):
        load_model(path)
    with pytest.raises(ConfigError, match="nope.yaml"):
        load_model(tmp_path / "nope.yaml")


def test_parse_blade_angles_cli() -> None:
    assert len(parse_blade_angles_deg("72,72,72,72,72")) == 5
    with pytest.raises(SimConfigError, match="--blades-deg"):
        parse_blade_angles_deg("90,90")
    with pytest.raises(SimConfigError):
        parse_blade_angles_deg("a,b")
