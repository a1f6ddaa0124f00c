"""Installable anywhere: the wheel (not editable) in a fresh venv outside the checkout carries
the default config as package data; `rig config init`, `--config-dir`/`$RIG_CONFIG` and
`python -m rig` work from another folder, and the quick protocol runs there."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import venv
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _run(cmd, cwd, env=None, timeout=600):
    proc = subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout)
    assert proc.returncode == 0, f"{cmd}: rc {proc.returncode}\n{proc.stdout}\n{proc.stderr}"
    return proc


@pytest.fixture(scope="module")
def installed(tmp_path_factory):
    base = tmp_path_factory.mktemp("wheel")
    _run([sys.executable, "-m", "pip", "wheel", "-q", "--no-deps", "-w", str(base / "dist"),
          str(ROOT)], cwd=base)
    (wheel,) = (base / "dist").glob("aberdeen_rig-*.whl")
    env_dir = base / "venv"
    venv.create(env_dir, with_pip=True)
    py = env_dir / "bin" / "python"
    _run([str(py), "-m", "pip", "install", "-q", str(wheel)], cwd=base, timeout=900)
    work = base / "elsewhere"
    work.mkdir()
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "RIG_CONFIG")}
    return py, work, env


def test_the_wheel_ships_the_config_and_runs_the_quick_protocol_elsewhere(installed):
    py, work, env = installed
    rig = py.parent / "rig"
    shown = json.loads(_run([str(rig), "config", "--json"], cwd=work, env=env).stdout)
    assert shown["source"] == "package" and all(shown["files"].values()), shown
    assert str(ROOT) not in shown["config_dir"]
    quick = Path(shown["config_dir"]) / "protocols" / "tob-quick.yaml"
    _run([str(rig), "run", "tob", "--protocol", str(quick), "--no-live", "--out", "runs"],
         cwd=work, env=env, timeout=900)
    assert list((work / "runs").glob("*/results.csv"))
    assert _run([str(py), "-m", "rig", "--version"], cwd=work, env=env).stdout.startswith("rig ")


def test_a_labs_own_config_folder(installed):
    py, work, env = installed
    rig = py.parent / "rig"
    _run([str(rig), "config", "init", "lab"], cwd=work, env=env)
    again = subprocess.run([str(rig), "config", "init", "lab"], cwd=work, env=env,
                           capture_output=True, text=True)
    assert again.returncode == 2 and "--force" in again.stderr and "Traceback" not in again.stderr
    shown = json.loads(_run([str(rig), "--config-dir", "lab", "config", "--json"], cwd=work,
                            env=env).stdout)
    assert shown["config_dir"] == str((work / "lab").resolve()) and shown["source"] == "$RIG_CONFIG"
    check = _run([str(rig), "check", "--bus", "sim", "--duration", "1", "--json"], cwd=work,
                 env={**env, "RIG_CONFIG": str(work / "lab")})
    assert json.loads(check.stdout)
    bad = subprocess.run([str(rig), "--config-dir", "nowhere", "check", "--bus", "sim"], cwd=work,
                         env=env, capture_output=True, text=True)
    assert bad.returncode == 2 and "nowhere" in bad.stderr and "Traceback" not in bad.stderr
