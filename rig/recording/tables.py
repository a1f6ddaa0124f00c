"""Recordings as tables: pandas DataFrames for notebooks, per-device CSV or Parquet files.

``open_recording(path).to_dataframe("dynamometer")`` gives one row per decoded sample, one
column per field of the device's JSON Schema, in its order: calibrated SI values (each name
carries its unit, ``fz_N``, ``mz_Nm``), ``t_s`` the device's sample time and ``rx_time_s`` the
host receive time (bus clock, simulated seconds in a simulated session), and ``log_time`` the
time on the recording clock (UTC). A value that was not finite (left out of the message, or
``null`` in older files) is NaN. The same works for ``/events`` and ``/results/steps``.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import TYPE_CHECKING, Any

from rig.errors import RecordingError
from rig.recording.format import DEVICE_TOPIC_PREFIX

if TYPE_CHECKING:  # pragma: no cover
    import pandas as pd

#: per-device table formats of ``rig export --format``: name -> file suffix
TABLE_FORMATS = {"csv-tables": ".csv", "parquet": ".parquet"}
_DTYPES = {"number": "float64", "integer": "int64", "boolean": "bool", "string": "object"}


def topic_of(reader: Any, name: str) -> str:
    """The topic of ``name``: a device (``dynamometer``) or a topic (``/results/steps``)."""
    topic = name if name.startswith("/") else DEVICE_TOPIC_PREFIX + name
    if topic not in reader.channels:
        devices = [t[len(DEVICE_TOPIC_PREFIX):] for t in reader.device_topics()]
        raise RecordingError(
            f"{reader.path}: no channel {topic} (devices: {', '.join(devices) or 'none'})"
        )
    return topic


def topic_dataframe(reader: Any, name: str) -> "pd.DataFrame":
    """One JSON channel of an open recording as a DataFrame (see the module docstring)."""
    import numpy as np
    import pandas as pd

    topic = topic_of(reader, name)
    properties = reader.schema(topic).get("properties", {})
    times: list[int] = []
    rows: list[dict[str, Any]] = []
    for batch_times, batch in reader.message_batches(topic):
        times.extend(batch_times)
        rows.extend(batch)
    frame = pd.DataFrame.from_records(rows) if rows else pd.DataFrame()
    columns = list(properties) + [c for c in frame.columns if c not in properties]
    frame = frame.reindex(columns=columns)
    for column, prop in properties.items():
        kind = prop.get("type")
        if isinstance(kind, list):  # older files: ["number", "null"]
            kind = next((k for k in kind if k != "null"), None)
        if kind == "number":  # None (older files) and absent values alike become NaN
            frame[column] = pd.to_numeric(frame[column], errors="coerce").astype("float64")
        elif kind in _DTYPES and not frame[column].isna().any():
            frame[column] = frame[column].astype(_DTYPES[kind])
    offset = reader.log_time_offset_ns()
    frame["log_time"] = pd.to_datetime(np.asarray(times, dtype="int64"), unit="ns", utc=True)
    frame.attrs.update(topic=topic, log_time_offset_ns=offset,
                       units={c: p["unit"] for c, p in properties.items() if "unit" in p})
    return frame


def export_tables(
    path: str | os.PathLike[str],
    output: str | os.PathLike[str],
    fmt: str = "csv-tables",
    devices: list[str] | None = None,
    *,
    force: bool = False,
) -> dict[str, int]:
    """Write one table per device (``OUTPUT/<device>.csv`` or ``.parquet``) from
    :func:`topic_dataframe`; returns the row count per device. The folder is written through
    :func:`rig.output.atomic_folder`."""
    from rig.output import atomic_folder
    from rig.recording.reader import open_recording

    if fmt not in TABLE_FORMATS:
        raise RecordingError(f"export: table format: expected one of "
                             f"{', '.join(TABLE_FORMATS)}, found {fmt!r}")
    if fmt == "parquet":
        try:
            import pyarrow  # noqa: F401
        except ImportError:
            raise RecordingError("export --format parquet: needs pyarrow (pip install "
                                 "'aberdeen-rig[sweep]'), found none; use --format "
                                 "csv-tables") from None
    counts: dict[str, int] = {}
    with open_recording(path) as rec:
        names = devices or [t[len(DEVICE_TOPIC_PREFIX):] for t in rec.device_topics()]
        for name in names:
            topic_of(rec, name)
        if not names:
            raise RecordingError(f"{path}: no decoded device channels (/devices/*) to export")
        with atomic_folder(output, force=force, inputs=(path,)) as tmp:
            for name in names:
                frame = topic_dataframe(rec, name)
                target = Path(tmp) / f"{name}{TABLE_FORMATS[fmt]}"
                if fmt == "parquet":
                    frame.to_parquet(target, index=False)
                else:
                    out = frame.copy()
                    out["log_time"] = out["log_time"].map(lambda t: t.isoformat())
                    out.to_csv(target, index=False)
                counts[name] = len(frame)
    return counts
