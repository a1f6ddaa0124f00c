"""Where the configuration lives: the one place that knows the ``config/`` folder.

In order: the folder named by ``$RIG_CONFIG`` (``rig --config-dir DIR`` sets it), else the
checkout's ``config/`` (beside ``rig/``), else the copy shipped in the wheel as the package data
``rig.default_config``. ``rig config init DIR`` copies the defaults into a folder to edit.
The paths are fixed when this module is first imported (the CLI sets ``$RIG_CONFIG`` before).
"""

from __future__ import annotations

import os
from pathlib import Path

ENV_VAR = "RIG_CONFIG"
#: the files a configuration folder holds (relative paths)
CONFIG_FILES = ("rig.yaml", "sim.yaml", "aberdeen.dbc", "analysis.yaml",
                "models/nandakumar2013.yaml", "protocols/tob.yaml", "protocols/tob-quick.yaml")


def packaged_config_dir() -> Path:
    """The default configuration: the checkout's ``config/``, else the installed copy."""
    checkout = Path(__file__).resolve().parents[2] / "config"
    if (checkout / "rig.yaml").is_file():
        return checkout
    from importlib.util import find_spec

    spec = find_spec("rig.default_config")  # a folder of data, no __init__.py: a namespace
    locations = list(spec.submodule_search_locations or []) if spec else []
    return Path(locations[0]) if locations else checkout


def _config_dir() -> Path:
    chosen = os.environ.get(ENV_VAR)
    if chosen:
        return Path(chosen).expanduser().resolve()
    return packaged_config_dir()


def config_dir_problem() -> str | None:
    """One line when ``$RIG_CONFIG`` names no configuration folder, else None."""
    chosen = os.environ.get(ENV_VAR)
    if not chosen:
        return None
    path = Path(chosen).expanduser()
    if not path.is_dir():
        return f"config folder {chosen} ({ENV_VAR} or --config-dir): expected a folder, found none"
    if not (path / "rig.yaml").is_file():
        return (f"config folder {chosen} ({ENV_VAR} or --config-dir): expected rig.yaml in it, "
                "found none (rig config init DIR makes a complete one)")
    return None


CONFIG_DIR = _config_dir()
DEFAULT_RIG_CONFIG = CONFIG_DIR / "rig.yaml"
DEFAULT_DBC = CONFIG_DIR / "aberdeen.dbc"
DEFAULT_SIM_CONFIG = CONFIG_DIR / "sim.yaml"
DEFAULT_MODEL = CONFIG_DIR / "models" / "nandakumar2013.yaml"
DEFAULT_PROTOCOL = CONFIG_DIR / "protocols" / "tob.yaml"
QUICK_PROTOCOL = CONFIG_DIR / "protocols" / "tob-quick.yaml"
DEFAULT_ANALYSIS_CONFIG = CONFIG_DIR / "analysis.yaml"
