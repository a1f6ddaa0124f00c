"""Export a recording: raw frames through python-can's log writers, decoded samples to CSV."""

from __future__ import annotations

import csv
import os
from collections.abc import Iterable
from pathlib import Path
from typing import Any

from rig.errors import RecordingError
from rig.recording.reader import DEVICE_TOPIC_PREFIX, open_recording

#: format name -> file suffix python-can knows it by
FRAME_FORMATS = {"candump": ".log", "blf": ".blf", "asc": ".asc"}
FORMATS = (*FRAME_FORMATS, "csv")


def _frame_writer(fmt: str, output: Path, channel: str) -> Any:
    import can

    if fmt == "candump":
        return can.CanutilsLogWriter(output, channel=channel)
    if fmt == "blf":
        return can.BLFWriter(output)
    if fmt == "asc":
        return can.ASCWriter(output)
    raise RecordingError(f"export: unknown format {fmt!r} (expected one of {', '.join(FORMATS)})")


def export_frames(
    path: str | os.PathLike[str],
    output: str | os.PathLike[str],
    fmt: str,
    *,
    channel: str = "can0",
    start_s: float | None = None,
    end_s: float | None = None,
) -> int:
    """Write the raw frames of a recording as candump ``.log``, BLF or ASC; returns the count.

    ``start_s``/``end_s`` are relative to the first frame of the recording.
    """
    output = Path(output)
    with open_recording(path) as rec:
        if not rec.has_frames():
            raise RecordingError(f"{path}: no raw frames to export (channel /can/raw is missing)")
        t0 = None
        if start_s is not None or end_s is not None:
            t0 = rec.time_range_ns()[0] / 1e9
        lo = None if start_s is None else t0 + start_s  # type: ignore[operator]
        hi = None if end_s is None else t0 + end_s  # type: ignore[operator]
        output.parent.mkdir(parents=True, exist_ok=True)
        writer = _frame_writer(fmt, output, channel)
        count = 0
        try:
            for msg in rec.frames(lo, hi):
                writer.on_message_received(msg)
                count += 1
        finally:
            writer.stop()
    return count


def export_csv(
    path: str | os.PathLike[str],
    output: str | os.PathLike[str],
    devices: Iterable[str] | None = None,
) -> dict[str, int]:
    """Write the decoded device samples as one CSV; returns the row count per device.

    Columns: ``device``, ``log_time_s`` (host receive time), then the union of every device's
    fields in their recorded order (blank where a device has no such field). Rows are grouped
    by device, in recorded order within a device.
    """
    with open_recording(path) as rec:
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
        output = Path(output)
        output.parent.mkdir(parents=True, exist_ok=True)
        with open(output, "w", newline="") as f:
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
