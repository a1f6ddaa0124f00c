"""The metadata records of a recording: software versions, session, media types."""

from __future__ import annotations

import datetime as _dt
import getpass
import json
import os
import platform
import socket
import subprocess
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from rig.recording.schema import _plain


def git_commit(path: str | os.PathLike[str] | None = None) -> str:
    """The git commit of the source tree (``-dirty`` if modified), or ``unknown``."""
    where = Path(path) if path else Path(__file__).resolve().parent
    try:
        commit = subprocess.run(
            ["git", "rev-parse", "HEAD"], cwd=where, capture_output=True, text=True, timeout=5
        )
        if commit.returncode != 0:
            return "unknown"
        dirty = subprocess.run(
            ["git", "status", "--porcelain", "--untracked-files=no"],
            cwd=where,
            capture_output=True,
            text=True,
            timeout=5,
        )
        return commit.stdout.strip() + ("-dirty" if dirty.stdout.strip() else "")
    except (OSError, subprocess.SubprocessError):
        return "unknown"


#: JSON Schema of the ``rig`` metadata record, the one shape every recording writes (through
#: :func:`rig_metadata`; MCAP metadata values are strings, lists as JSON text)
RIG_METADATA_SCHEMA: dict[str, Any] = {
    "$schema": "https://json-schema.org/draft/2020-12/schema",
    "title": "aberdeen rig metadata",
    "type": "object",
    "properties": {
        "rig": {"type": "string", "description": "rig.yaml `rig`: the rig's name"},
        "config": {"type": "string", "description": "path of the rig.yaml used"},
        "dbc": {"type": "string", "description": "path of the DBC used"},
        "bus": {"type": "string", "description": "bus spec (sim, socketcan:can0, ...)"},
        "mode": {"type": "string", "enum": ["accelerated", "realtime"]},
        "devices": {"type": "string", "description": "JSON list of the rig.yaml devices"},
        "plant": {"type": "string",
                  "description": "simulated rig: path of the sim.yaml used ('' on a real rig)"},
        "blade_spacing_deg": {"type": "string",
                              "description": "simulated rig: JSON list of the bit's blade "
                              "spacing, deg ('' on a real rig)"},
    },
    "required": ["rig", "config", "dbc", "bus", "mode", "devices", "plant",
                 "blade_spacing_deg"],
    "additionalProperties": False,
}


def rig_metadata(config: Any, bus: str, mode: str,
                 plant: Any = None) -> dict[str, str]:
    """The ``rig`` metadata record (:data:`RIG_METADATA_SCHEMA`) of a session on ``config``
    (a ``RigConfig``), with the simulated plant's mapping when there is one."""
    spacing: Any = ""
    plant_file = ""
    if isinstance(plant, dict):
        plant_file = str(plant.get("_file", ""))
        bit = plant.get("bit")
        if isinstance(bit, dict) and bit.get("blade_spacing_deg") is not None:
            spacing = json.dumps([float(a) for a in bit["blade_spacing_deg"]])
    return {
        "rig": str(config.rig),
        "config": str(config.path),
        "dbc": str(config.dbc_path),
        "bus": str(bus),
        "mode": "accelerated" if mode == "accelerated" else "realtime",
        "devices": json.dumps(list(config.devices)),
        "plant": plant_file,
        "blade_spacing_deg": spacing,
    }


def software_metadata() -> dict[str, str]:
    """The ``software`` metadata record: versions of this package and its key libraries."""
    from importlib.metadata import PackageNotFoundError, version

    from rig import __version__

    out = {
        "package": "aberdeen-rig",
        "version": __version__,
        "git_commit": git_commit(),
        "python": platform.python_version(),
    }
    for dist in ("python-can", "cantools", "mcap", "rerun-sdk", "numpy"):
        try:
            out[dist] = version(dist)
        except PackageNotFoundError:
            pass
    return out


def session_metadata(
    bus: str = "",
    operator_name: str | None = None,
    bit: str = "",
    rock: str = "",
    notes: str = "",
    **extra: Any,
) -> dict[str, str]:
    """The ``session`` metadata record: who, where, when, on which bus, bit and rock."""
    try:
        user = operator_name or getpass.getuser()
    except (KeyError, OSError):
        user = operator_name or "unknown"
    out = {
        "host": socket.gethostname(),
        "operator": user,
        "started_utc": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
        "bus": bus,
        "bit": bit,
        "rock": rock,
        "notes": notes,
    }
    out.update({k: _metadata_value(v) for k, v in extra.items()})
    return out


#: what the live view shows of a session (:func:`session_properties`): (shown name, metadata
#: record, key) in order
SESSION_PROPERTIES = (
    ("rig", "rig", "rig"), ("protocol", "protocol", "description"), ("bit", "session", "bit"),
    ("rock", "session", "rock"), ("operator", "session", "operator"),
    ("bus", "session", "bus"), ("mode", "session", "mode"),
    ("started_utc", "session", "started_utc"), ("session_id", "session", "session_id"),
)


def session_properties(metadata: Mapping[str, Mapping[str, Any]]) -> dict[str, str]:
    """The properties of a session the viewer shows (rig, protocol, bit, rock, operator, ...)
    from a recording's metadata records (a recorder's, or a file's); blank ones are left out
    (the protocol's path stands in for a missing description)."""
    out: dict[str, str] = {}
    for shown, record, key in SESSION_PROPERTIES:
        value = (metadata.get(record) or {}).get(key)
        if shown == "protocol" and not value:
            value = (metadata.get("protocol") or {}).get("path")
        if shown == "rig" and not value:
            value = (metadata.get("rig") or {}).get("name")  # older files
        if value not in (None, ""):
            out[shown] = str(value)
    return out


def _metadata_value(value: Any) -> str:
    if isinstance(value, str):
        return value
    return json.dumps(_plain(value))


_MEDIA_TYPES = {
    ".yaml": "application/yaml",
    ".yml": "application/yaml",
    ".dbc": "text/plain",
    ".json": "application/json",
    ".txt": "text/plain",
}
