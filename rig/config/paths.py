"""Where the default configuration lives: the one place that knows the ``config/`` folder."""

from __future__ import annotations

from pathlib import Path

CONFIG_DIR = Path(__file__).resolve().parents[2] / "config"
DEFAULT_RIG_CONFIG = CONFIG_DIR / "rig.yaml"
DEFAULT_DBC = CONFIG_DIR / "aberdeen.dbc"
DEFAULT_SIM_CONFIG = CONFIG_DIR / "sim.yaml"
DEFAULT_MODEL = CONFIG_DIR / "models" / "nandakumar2013.yaml"
DEFAULT_PROTOCOL = CONFIG_DIR / "protocols" / "tob.yaml"
DEFAULT_ANALYSIS_CONFIG = CONFIG_DIR / "analysis.yaml"
