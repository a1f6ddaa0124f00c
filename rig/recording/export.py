"""Export a recording: raw frames through python-can's log writers, decoded samples to CSV."""

from __future__ import annotations

import csv
import os
from collections.abc import Iterable
from pathlib import Path
from typing import Any

from rig.errors import RecordingError
from rig.output import atomic_output
from rig.recording.reader import DEVICE_TOPIC_PREFIX, open_recording
from rig.values import EPOCH_THRESHOLD_S

#: format name -> file suffix python-can knows it by
FRAME_FORMATS = {"candump": ".log", "blf": ".blf", "asc": ".asc", "mf4": ".mf4"}
#: one MCAP message per frame (can_msgs/msg/Frame, rig.recording.can_formats)
MCAP_FRAMES = "mcap-frames"
FORMATS = (*FRAME_FORMATS, MCAP_FRAMES, "csv", "csv-tables", "parquet")
SUFFIXES = {**FRAME_FORMATS, MCAP_FRAMES: ".mcap", "csv": ".csv"}
#: how frame times are written: as recorded (the recording's clock), from 0 at the first
#: frame, or as wall-clock epoch seconds (a simulated recording: its start time + offset)
TIME_BASES = ("recorded", "relative", "absolute")


def _frame_writer(fmt: str, output: Path, channel: str) -> Any:
    import can

    if fmt == "candump":
        return can.CanutilsLogWriter(output, channel=channel)
    if fmt == "blf":
        return can.BLFWriter(output)
    if fmt == "asc":
        return can.ASCWriter(output)
    if fmt == "mf4":
        try:
            import asammdf  # noqa: F401 - python-can's MF4Writer needs it
        except ImportError:
            raise RecordingError("export --format mf4: python-can's MF4 writer needs asammdf "
                                 "(pip install 'aberdeen-rig[mf4]'), found none") from None
        return can.MF4Writer(output)
    raise RecordingError(f"export: unknown format {fmt!r} (expected one of {', '.join(FORMATS)})")


def _time_shift(rec: Any, time_base: str, t0: float) -> float:
    """Seconds to add to each recorded timestamp for ``time_base``."""
    if time_base == "recorded":
        return 0.0
    if time_base == "relative":
        return -t0
    if t0 >= EPOCH_THRESHOLD_S:
        return 0.0
    offset_ns = rec.log_time_offset_ns()
    if offset_ns:  # the recording clock: the wall-clock time the session ran at
        return offset_ns / 1e9
    import datetime as dt  # older files: the session's start (to the second)

    started = rec.metadata().get("session", {}).get("started_utc", "")
    try:
        epoch = dt.datetime.fromisoformat(started).timestamp()
    except ValueError:
        raise RecordingError(
            f"{rec.path}: --time absolute: expected a session start time (metadata "
            f"session.started_utc), found {started!r}"
        ) from None
    return epoch - t0


def export_frames(
    path: str | os.PathLike[str],
    output: str | os.PathLike[str],
    fmt: str,
    *,
    channel: str = "can0",
    start_s: float | None = None,
    end_s: float | None = None,
    force: bool = False,
    time_base: str = "recorded",
) -> int:
    """Write the raw frames of a recording as candump ``.log``, BLF, ASC or MF4 (ASAM MDF 4,
    python-can's writer over asammdf); returns the count.

    ``start_s``/``end_s`` are relative to the first frame of the recording. Frames the host
    sends (:func:`rig.recording.to_bus.host_sent_ids`) are marked Tx (``is_rx=False``), the
    others Rx. ``time_base``: one of :data:`TIME_BASES`. The output follows
    :mod:`rig.output` (temporary sibling, renamed into place when complete).
    """
    from rig.recording.to_bus import host_sent_ids

    if time_base not in TIME_BASES:
        raise RecordingError(f"export: time base: expected one of {', '.join(TIME_BASES)}, "
                             f"found {time_base!r}")
    with atomic_output(output, force=force, inputs=(path,)) as tmp, open_recording(path) as rec:
        if not rec.has_frames():
            raise RecordingError(f"{path}: no raw frames to export (channel /can/raw is missing)")
        t0 = rec.time_range_ns()[0] / 1e9
        lo = None if start_s is None else t0 + start_s
        hi = None if end_s is None else t0 + end_s
        shift = _time_shift(rec, time_base, t0)
        host = host_sent_ids(rec)
        writer = _frame_writer(fmt, tmp, channel)
        count = 0
        try:
            for msg in rec.frames(lo, hi):
                if not msg.is_extended_id:
                    msg.is_rx = msg.arbitration_id not in host
                msg.timestamp += shift
                writer.on_message_received(msg)
                count += 1
        finally:
            writer.stop()
    return count


def export_csv(
    path: str | os.PathLike[str],
    output: str | os.PathLike[str],
    devices: Iterable[str] | None = None,
    *,
    force: bool = False,
) -> dict[str, int]:
    """Write the decoded device samples as one CSV; returns the row count per device.

    Columns: ``device``, ``log_time_s`` (host receive time), then the union of every device's
    fields in their recorded order (blank where a device has no such field). Rows are grouped
    by device, in recorded order within a device.
    """
    with atomic_output(output, force=force, inputs=(path,)) as tmp, open_recording(path) as rec:
        topics = rec.device_topics()
        if devices:
            wanted = [DEVICE_TOPIC_PREFIX + d for d in devices]
            missing = [t for t in wanted if t not in rec.channels]
            if missing:
                raise RecordingError(
                    f"{path}: no channel {', '.join(missing)} (devices: "
                    f"{', '.join(t[len(DEVICE_TOPIC_PREFIX) :] for t in topics) or 'none'})"
                )
            topics = wanted
        if not topics:
            raise RecordingError(f"{path}: no decoded device channels (/devices/*) to export")
        columns: list[str] = []
        for topic in topics:
            for name in rec.schema(topic).get("properties", {}):
                if name not in columns:
                    columns.append(name)
        counts: dict[str, int] = {}
        with open(tmp, "w", newline="") as f:
            writer = csv.writer(f)
            writer.writerow(["device", "log_time_s", *columns])
            for topic in topics:
                device = topic[len(DEVICE_TOPIC_PREFIX) :]
                n = 0
                for times, batch in rec.message_batches(topic):
                    rows = [
                        [
                            device,
                            repr(t / 1e9),
                            *("" if (v := m.get(c)) is None else v for c in columns),
                        ]
                        for t, m in zip(times, batch)
                    ]
                    writer.writerows(rows)
                    n += len(rows)
                counts[device] = n
    return counts
