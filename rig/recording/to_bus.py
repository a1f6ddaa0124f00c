"""Replaying a recording back onto a CAN bus, like ``canplayer`` (no rerun needed).

The raw frames go out with their original relative timing. Actuator frames are refused (not
sent, counted) unless ``allow_actuation=True``: the frames the host sends according to the
recording's DBC, the project's current DBC, and any frame the rig config names as a command
(see :func:`actuator_ids`).
"""

from __future__ import annotations

import logging
import math
import os
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from rig.errors import RecordingError
from rig.recording.format import array_to_messages
from rig.recording.reader import RecordingReader, open_recording

log = logging.getLogger(__name__)

HOST_NODE = "HOST"


@dataclass
class ReplayReport:
    """What a replay did."""

    frames: int = 0
    refused_actuator_frames: int = 0
    points: dict[str, int] = field(default_factory=dict)
    events: int = 0
    steps: int = 0
    recording_s: float = 0.0
    wall_s: float = 0.0

    @property
    def speedup(self) -> float:
        """Recording seconds replayed per wall second."""
        return self.recording_s / self.wall_s if self.wall_s > 0 else math.inf


def recording_config(rec: RecordingReader) -> tuple[Any, Any]:
    """``(rig_config_raw, cantools_db)`` as used for the recording.

    From the recording's attachments (the rig YAML and the DBC) when present, else the
    project's ``config/rig.yaml`` and the DBC it names.
    """
    from rig.config.rig import load_dbc, load_rig_config, parse_rig_config

    attachments = rec.attachments()
    yaml_name = next((n for n in attachments if n.endswith((".yaml", ".yml")) and "rig" in n), None)
    dbc_name = next((n for n in attachments if n.lower().endswith(".dbc")), None)
    if yaml_name is None or dbc_name is None:
        default = load_rig_config()
    with tempfile.TemporaryDirectory() as tmp:
        if dbc_name is not None:
            dbc_path = Path(tmp) / dbc_name
            dbc_path.write_bytes(attachments[dbc_name])
            db = load_dbc(dbc_path)
        else:
            db = default.load_dbc()
        if yaml_name is not None:
            from rig.config.loader import parse_yaml

            try:
                raw = parse_yaml(attachments[yaml_name], f"{rec.path}:{yaml_name}").data
                if dbc_name is not None:
                    raw = dict(raw)
                    raw["dbc"] = str(dbc_path)
                    raw = parse_rig_config(raw, f"{rec.path}:{yaml_name}", check_dbc=False).raw
            except Exception as err:
                log.warning(
                    "%s: attached %s unusable (%s); using config/rig.yaml", rec.path, yaml_name, err
                )
                raw = load_rig_config().raw
        else:
            raw = default.raw
    return raw, db


def actuator_ids(db: Any) -> set[int]:
    """Frame ids the host sends to actuators (DBC messages whose sender is HOST)."""
    return {m.frame_id for m in db.messages if HOST_NODE in (m.senders or [])}


def _command_ids(raw: Any, dbs: list[Any]) -> set[int]:
    """Ids of the frames a rig config names as a device's ``command``, looked up in ``dbs``."""
    names = set()
    devices = raw.get("devices", {}) if isinstance(raw, dict) else {}
    for device in devices.values() if isinstance(devices, dict) else ():
        if isinstance(device, dict) and isinstance(device.get("command"), str):
            names.add(device["command"])
    ids = set()
    for db in dbs:
        for message in db.messages:
            if message.name in names:
                ids.add(message.frame_id)
    return ids


def host_sent_ids(rec: RecordingReader, db: Any = None) -> set[int]:
    """Every frame id the host sends: the union of the HOST frames of the recording's DBC
    (or ``db``), of the project's current DBC, and of the frames the recording's and the
    current rig config name as a command. An edited attachment cannot shrink it below what
    the project's own DBC and config say."""
    from rig.config.rig import load_rig_config

    raw, recorded_db = recording_config(rec)
    current = load_rig_config()
    dbs = [recorded_db, current.load_dbc()] + ([db] if db is not None else [])
    ids = set().union(*(actuator_ids(d) for d in dbs))
    return ids | _command_ids(raw, dbs) | _command_ids(current.raw, dbs)



def _time_bounds(
    rec: RecordingReader, start_s: float | None, end_s: float | None
) -> tuple[float, float | None, float | None]:
    t0 = rec.time_range_ns()[0] / 1e9
    lo = None if start_s is None else t0 + start_s
    hi = None if end_s is None else t0 + end_s
    return t0, lo, hi


def _pace(wall0: float, recording_elapsed_s: float, speed: float) -> None:
    if not speed or not math.isfinite(speed):
        return
    due = wall0 + recording_elapsed_s / speed
    delay = due - time.monotonic()
    if delay > 0:
        time.sleep(delay)


def replay_to_bus(
    path: str | os.PathLike[str],
    bus: Any,
    *,
    start_s: float | None = None,
    end_s: float | None = None,
    speed: float = 1.0,
    allow_actuation: bool = False,
    db: Any = None,
) -> ReplayReport:
    """Send the raw frames of a recording onto ``bus`` with their original relative timing.

    ``speed`` > 1 replays faster (``inf``: no waiting). Actuator frames (see
    :func:`host_sent_ids`: the recording's and the project's DBC and rig config, and ``db``
    if given) are not sent unless ``allow_actuation``; they are counted in
    ``refused_actuator_frames``.
    """
    import can

    if not (speed > 0):
        raise RecordingError(f"replay: --speed must be > 0, found {speed}")
    report = ReplayReport()
    wall0 = time.monotonic()
    with open_recording(path) as rec:
        if not rec.has_frames():
            raise RecordingError(
                f"{rec.path}: no raw frames to replay (channel /can/raw is missing)"
            )
        refused = set() if allow_actuation else host_sent_ids(rec, db)
        _, lo, hi = _time_bounds(rec, start_s, end_s)
        first: float | None = None
        last = 0.0
        for batch in rec.frame_batches(lo, hi):
            if refused:
                mask = np.isin(batch["arbitration_id"], list(refused)) & (
                    (batch["flags"] & 0x01) == 0
                )
                report.refused_actuator_frames += int(mask.sum())
                batch = batch[~mask]
                if not len(batch):
                    continue
            for msg in array_to_messages(batch):
                if first is None:
                    first = msg.timestamp
                last = msg.timestamp
                _pace(wall0, msg.timestamp - first, speed)
                try:
                    bus.send(msg)
                except can.CanError as err:
                    raise RecordingError(
                        f"replay: sending frame {report.frames + 1} "
                        f"(0x{msg.arbitration_id:X}) failed: {err}"
                    ) from err
                report.frames += 1
        report.recording_s = 0.0 if first is None else last - first
    report.wall_s = time.monotonic() - wall0
    return report
