"""The one YAML loader: duplicate and unknown keys, numbers, encodings, lines, the CLI's one line."""

from __future__ import annotations

import re
import shutil
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

import pytest

from rig.cli import main as rig_main
from rig.config.analysis import load_analysis_config
from rig.config.loader import parse_yaml, read_yaml
from rig.config.model import load_model
from rig.config.paths import (
    DEFAULT_ANALYSIS_CONFIG,
    DEFAULT_DBC,
    DEFAULT_MODEL,
    DEFAULT_PROTOCOL,
    DEFAULT_RIG_CONFIG,
    DEFAULT_SIM_CONFIG,
)
from rig.config.plan import load_tob_plan_config
from rig.config.rig import load_rig_config
from rig.config.sim import load_plant_config
from rig.errors import ConfigError

FORMAT = re.compile(r"^(?P<file>.+):(?P<line>\d+): (?P<key>\S+): expected (?P<exp>.+), "
                    r"found (?P<found>.+)$")


def _copy_with(tmp_path: Path, source: Path, anchor: str, extra: str, name: str) -> tuple[Path, int]:
    """``source`` copied to ``tmp_path/name`` with ``extra`` (one line) after the ``anchor`` line;
    returns the path and the 1-based line of the inserted text."""
    lines = source.read_text(encoding="utf-8").splitlines()
    index = next(i for i, line in enumerate(lines) if line.startswith(anchor))
    lines.insert(index + 1, extra)
    path = tmp_path / name
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    shutil.copy(DEFAULT_DBC, tmp_path / DEFAULT_DBC.name)  # rig.yaml names it relative to itself
    return path, index + 2


def _parts(err: ConfigError) -> dict[str, str]:
    text = str(err)
    assert "\n" not in text
    match = FORMAT.match(text)
    assert match, text
    return match.groupdict()


# ----------------------------------------------------------------------------- duplicate keys
def test_duplicate_key_is_rejected_with_its_line(tmp_path: Path) -> None:
    path, line = _copy_with(tmp_path, DEFAULT_RIG_CONFIG, "  tob_Nm:", "  tob_Nm: 500.0",
                            "lab-rig.yaml")
    with pytest.raises(ConfigError) as info:
        load_rig_config(path)
    parts = _parts(info.value)
    assert parts["file"] == str(path) and int(parts["line"]) == line
    assert parts["key"] == "tob_Nm" and "each key once" in parts["exp"]
    assert f"first on line {line - 1}" in parts["found"]


def test_duplicate_top_level_key_in_any_file_and_merge_keys_still_work(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match=r"^x.yaml:3: a: expected each key once"):
        parse_yaml("a: 1\nb: 2\na: 3\n", "x.yaml")
    doc = parse_yaml("base: &b {x: 1, y: 2}\nuse:\n  <<: *b\n  y: 3\n", "m.yaml")
    assert doc.data["use"] == {"x": 1, "y": 3}


# ----------------------------------------------------------------------------- unknown keys
Loader = Callable[[Path], object]
UNKNOWN_KEY_CASES: list[tuple[str, Path, str, str, str, Loader]] = [
    ("rig", DEFAULT_RIG_CONFIG, "  tob_Nm:", "  tob_nm: 150.0", "limits.tob_nm", load_rig_config),
    ("sim", DEFAULT_SIM_CONFIG, "  inertia_kg_m2: 0.05", "  inertia_kg_m3: 0.05",
     "motor.inertia_kg_m3", load_plant_config),
    ("model", DEFAULT_MODEL, "    value: 0.108", "    unit: m", "parameters.bit_radius_m.unit",
     load_model),
    ("protocol", DEFAULT_PROTOCOL, "  window_s:", "  window_sec: 2.0", "settle.window_sec",
     load_tob_plan_config),
    ("analysis", DEFAULT_ANALYSIS_CONFIG, "  min_radius_m:", "  min_radius_mm: 0.005",
     "whirl.min_radius_mm", load_analysis_config),
]


@pytest.mark.parametrize(("kind", "source", "anchor", "extra", "key", "load"), UNKNOWN_KEY_CASES,
                         ids=[c[0] for c in UNKNOWN_KEY_CASES])
def test_unknown_key_in_every_file_kind_names_file_line_and_key(
        tmp_path: Path, kind: str, source: Path, anchor: str, extra: str, key: str,
        load: Loader) -> None:
    path, line = _copy_with(tmp_path, source, anchor, extra, f"my-{kind}.yml")
    with pytest.raises(ConfigError) as info:
        load(path)
    parts = _parts(info.value)
    assert (parts["file"], int(parts["line"]), parts["key"]) == (str(path), line, key)
    assert parts["exp"].startswith("one of the keys ")
    assert parts["found"] == f"unknown key {key.rsplit('.', 1)[1]!r}"
    allowed = parts["exp"].removeprefix("one of the keys ").split(", ")
    assert anchor.split(":")[0].strip() in allowed  # the neighbour the typo meant


def test_unknown_key_names_the_allowed_keys_and_comes_before_missing_ones() -> None:
    from rig.config.loader import validate
    from rig.config.rig import Limits

    doc = parse_yaml("speed_rpm: {min: 0.5, max: 10, maxx: 3}\n", "t.yaml")
    with pytest.raises(ConfigError) as info:
        validate(Limits, doc.data, doc=doc)  # the other limits are missing, on line 1 too
    assert str(info.value) == ("t.yaml:1: speed_rpm.maxx: expected one of the keys min, max, "
                               "found unknown key 'maxx'")


# ----------------------------------------------------------------------------- numbers
def test_exponent_without_dot_or_sign_is_a_float() -> None:
    data = parse_yaml("a: 1e9\nb: -2.5E-3\nc: 1.0e+9\nd: 3E2\ne: '1e9'\nf: 7\ng: .5\n",
                      "n.yaml").data
    assert data == {"a": 1e9, "b": -2.5e-3, "c": 1e9, "d": 300.0, "e": "1e9", "f": 7, "g": 0.5}
    assert isinstance(data["a"], float) and isinstance(data["f"], int)


def test_rig_yaml_with_exponents_loads(tmp_path: Path) -> None:
    text = DEFAULT_RIG_CONFIG.read_text().replace("bitrate_bps: 1000000", "bitrate_bps: 1e6")
    text = text.replace("tob_Nm: 150.0", "tob_Nm: 15e1")
    (tmp_path / "rig.yaml").write_text(text)
    shutil.copy(DEFAULT_DBC, tmp_path / DEFAULT_DBC.name)
    config = load_rig_config(tmp_path / "rig.yaml")
    assert config.bitrate_bps == 1_000_000 and config.limits.tob_Nm == 150.0


# ----------------------------------------------------------------------------- encodings, syntax
def test_non_utf8_bytes_give_one_line_with_the_line(tmp_path: Path) -> None:
    path = tmp_path / "sim.yaml"
    path.write_bytes(b"plant: x\ntime:\n  substep_s: 0.00025 # \xb5s\n")
    with pytest.raises(ConfigError) as info:
        load_plant_config(path)
    parts = _parts(info.value)
    assert (parts["file"], parts["line"], parts["key"]) == (str(path), "3", "(file)")
    assert "UTF-8" in parts["exp"] and "0xb5" in parts["found"]


def test_syntax_error_and_control_character_have_a_line(tmp_path: Path) -> None:
    with pytest.raises(ConfigError) as info:
        parse_yaml("a: 1\nb: [2, 3\nc: 4\n", "s.yaml")
    assert _parts(info.value)["exp"] == "valid YAML"
    with pytest.raises(ConfigError) as info:
        parse_yaml("a: 1\nb: \x07\n", "c.yaml")
    assert _parts(info.value)["line"] == "2"


def test_value_errors_carry_the_line_of_their_key(tmp_path: Path) -> None:
    text = DEFAULT_PROTOCOL.read_text().replace("ramp_rpm_per_s: 10.0", "ramp_rpm_per_s: -1")
    path = tmp_path / "p.yaml"
    path.write_text(text)
    expected = next(i for i, t in enumerate(text.splitlines(), 1) if t.startswith("ramp_rpm"))
    with pytest.raises(ConfigError) as info:
        load_tob_plan_config(path)
    assert info.value.line == expected and info.value.key == "ramp_rpm_per_s"
    assert read_yaml(path).line_of(("ramp_rpm_per_s",)) == expected


def test_missing_key_points_at_its_parent(tmp_path: Path) -> None:
    original = DEFAULT_SIM_CONFIG.read_text()
    # the motor's inertia line, with whatever comment it carries
    text = re.sub(r"(?m)^  inertia_kg_m2: 0\.05\b.*\n", "", original, count=1)
    assert text != original
    path = tmp_path / "sim.yaml"
    path.write_text(text)
    motor = next(i for i, t in enumerate(text.splitlines(), 1) if t.startswith("motor:"))
    with pytest.raises(ConfigError) as info:
        load_plant_config(path)
    assert (info.value.line, info.value.key) == (motor, "motor.inertia_kg_m2")
    assert str(info.value).endswith("expected a value (key missing), found nothing")


# ----------------------------------------------------------------------------- the CLI
def test_cli_check_with_a_bad_config_exits_2_with_one_line(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path, line = _copy_with(tmp_path, DEFAULT_RIG_CONFIG, "  tob_Nm:", "  tob_nm: 150.0",
                            "bad-rig.yaml")
    assert rig_main(["check", "--bus", "sim", "--config", str(path), "--duration", "0.1"]) == 2
    out, err = capsys.readouterr()
    assert out == "" and len(err.splitlines()) == 1
    assert err.startswith(f"rig check: error: {path}:{line}: limits.tob_nm: expected one of "
                          "the keys speed_rpm, ")
    assert err.rstrip().endswith(", found unknown key 'tob_nm'")


def test_cli_non_utf8_config_in_a_fresh_process(tmp_path: Path) -> None:
    path = tmp_path / "rig.yaml"
    path.write_bytes(DEFAULT_RIG_CONFIG.read_bytes().replace(b"aberdeen-ddrig", b"aberd\xe9en"))
    proc = subprocess.run([sys.executable, "-m", "rig.cli", "check", "--bus", "sim",
                           "--config", str(path), "--duration", "0.1"],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2
    assert "Traceback" not in proc.stderr and len(proc.stderr.splitlines()) == 1
    assert re.search(rf"{re.escape(str(path))}:3: \(file\): expected UTF-8 text, found byte 0xe9",
                     proc.stderr)
