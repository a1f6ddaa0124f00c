"""Replaying a recording: to the rerun viewer / an .rrd file, or back onto a CAN bus.

To rerun: the raw frames are read in batches (``RecordingReader.frame_batches``), decoded for
all frames of a time window at once with the analysis layer's vectorised DBC decoder
(``rig.analysis.frames``, calibration from the rig config attached to the recording, else
``config/rig.yaml``), and sent with ``rr.send_columns`` to the same entities as the live view
(:mod:`rig.view.liveview`); run events and step results come from ``/events`` and
``/results/steps``. A recording without raw frames is shown from its ``/devices/*`` channels.
A recording without our metadata or attachments still replays (default config and DBC).

To a bus (``replay_to_bus``): the raw frames with their original relative timing, like
``canplayer``. Actuator frames (the DBC messages the host sends, i.e. ``MOTOR_CMD``) are
refused (not sent, counted) unless ``allow_actuation=True``.
"""

from __future__ import annotations

import logging
import math
import os
import time
from collections.abc import Iterator
from typing import Any

import numpy as np

from rig.recording.reader import (
    DEVICE_TOPIC_PREFIX,
    EVENTS_TOPIC,
    STEPS_TOPIC,
    RecordingReader,
    open_recording,
)
from rig.recording.to_bus import (  # noqa: F401 - replay_to_bus, actuator_ids kept importable
    ReplayReport,
    _pace,
    _time_bounds,
    actuator_ids,
    recording_config,
    replay_to_bus,
)

log = logging.getLogger(__name__)

#: seconds of recording decoded at once (bounds memory for long sessions)
WINDOW_S = 30.0


def _decimate(n: int, rate_hz: float, display_hz: float | None) -> slice:
    if not display_hz or not math.isfinite(rate_hz) or rate_hz <= display_hz:
        return slice(None)
    return slice(None, None, max(1, int(round(rate_hz / display_hz))))


def _rate(t: np.ndarray) -> float:
    return 1.0 / float(np.median(np.diff(t))) if t.size > 2 else math.inf


def _rop_m_per_h(
    t: np.ndarray, position_m: np.ndarray, window_s: float
) -> tuple[np.ndarray, np.ndarray]:
    if t.size < 3:
        return t[:0], t[:0]
    n = max(1, int(round(window_s * _rate(t))))
    if t.size <= n:
        return t[:0], t[:0]
    dt = t[n:] - t[:-n]
    ok = dt > 0
    return t[n:][ok], ((position_m[n:] - position_m[:-n])[ok] / dt[ok]) * 3600.0


def _send_channels(view: Any, ch: Any, display_hz: float | None, report: ReplayReport) -> None:
    from rig.view.liveview import ORBIT_ENTITY, ROP_ENTITY, ROP_WINDOW_S, RPM_PER_RAD_S

    series = (
        ("speed/top", ch.top_t_s, ch.top_speed_rad_s, RPM_PER_RAD_S),
        ("speed/bottom", ch.bottom_t_s, ch.bottom_speed_rad_s, RPM_PER_RAD_S),
        ("speed/command", ch.cmd_t_s, ch.cmd_speed_rpm, 1.0),
        ("load/tob", ch.dyn_t_s, ch.mz_Nm, 1.0),
        ("load/wob", ch.dyn_t_s, ch.fz_N, 1e-3),
        ("spindle/position", ch.lvdt_t_s, ch.lvdt_position_m, 1e3),
    )
    for entity, t, values, scale in series:
        if t.size:
            sel = _decimate(t.size, _rate(t), display_hz)
            view.columns(entity, t[sel], values[sel] * scale)
            report.points[entity] = report.points.get(entity, 0) + len(t[sel])
    t_rop, rop = _rop_m_per_h(ch.lvdt_t_s, ch.lvdt_position_m, ROP_WINDOW_S)
    if t_rop.size:
        view.columns(ROP_ENTITY, t_rop, rop)
        report.points[ROP_ENTITY] = report.points.get(ROP_ENTITY, 0) + t_rop.size
    if ch.eddy_t_s.size:
        sel = _decimate(ch.eddy_t_s.size, _rate(ch.eddy_t_s), display_hz)
        view.orbit(ch.eddy_t_s[sel], ch.eddy_x_m[sel] * 1e3, ch.eddy_y_m[sel] * 1e3)
        report.points[ORBIT_ENTITY] = report.points.get(ORBIT_ENTITY, 0) + len(ch.eddy_t_s[sel])


def _windows(
    rec: RecordingReader, lo: float | None, hi: float | None, messages: dict[str, list[Any]]
) -> Iterator[list[np.ndarray]]:
    """Frame batches grouped into windows of about WINDOW_S seconds of recording; the JSON
    messages of the topics in ``messages`` are collected on the way (one pass over the file)."""
    from rig.recording.reader import RAW_TOPIC

    group: list[np.ndarray] = []
    window_end: float | None = None
    for topic, item in rec.frames_and_messages(lo, hi, tuple(messages)):
        if topic != RAW_TOPIC:
            messages[topic].append(item)
            continue
        if window_end is None:
            window_end = float(item["timestamp"][0]) + WINDOW_S
        group.append(item)
        if float(item["timestamp"][-1]) >= window_end:
            yield group
            group, window_end = [], None
    if group:
        yield group


def replay_to_view(
    path: str | os.PathLike[str],
    view: Any,
    *,
    start_s: float | None = None,
    end_s: float | None = None,
    speed: float | None = None,
    display_rate_hz: float | None = 200.0,
) -> ReplayReport:
    """Send a recording to a :class:`rig.view.liveview.LiveView` (any sink).

    ``start_s``/``end_s``: seconds from the start of the recording. ``speed``: None = as fast
    as possible (for ``--rrd``); else the recording's seconds per wall second, paced in slices
    of 0.1 s of recording.
    """
    from rig.analysis.frames import frames_to_channels
    from rig.config.rig import load_dbc  # noqa: F401 - imports (cantools) before the clock starts
    from rig.view.liveview import ORBIT_ENTITY  # noqa: F401

    wall0 = time.monotonic()
    report = ReplayReport()
    with open_recording(path) as rec:
        t0, lo, hi = _time_bounds(rec, start_s, end_s)
        first_t: float | None = None
        last_t: float | None = None
        wanted = {t: [] for t in (EVENTS_TOPIC, STEPS_TOPIC) if t in rec.channels}
        if rec.has_frames():
            raw, db = recording_config(rec)
            for group in _windows(rec, lo, hi, wanted):
                g0 = float(group[0]["timestamp"][0])
                first_t = g0 if first_t is None else first_t
                last_t = float(group[-1]["timestamp"][-1])
                slices = [group] if speed is None else _slices(group, 0.1)
                for piece in slices:
                    frames = np.concatenate(piece) if len(piece) > 1 else piece[0]
                    report.frames += len(frames)
                    if speed is not None:
                        _pace(wall0, float(frames["timestamp"][0]) - first_t, speed)
                    channels = frames_to_channels(
                        _by_id(frames), db, raw, file=f"{path}: rig config"
                    )
                    _send_channels(view, channels, display_rate_hz, report)
        else:
            first_t, last_t = _replay_device_channels(rec, view, lo, hi, display_rate_hz, report)
            wanted = {t: [m for _, m in rec.messages(t)] for t in wanted}
        _replay_events(wanted, view, lo, hi, report)
    view.send()
    report.wall_s = time.monotonic() - wall0
    if first_t is not None and last_t is not None:
        report.recording_s = last_t - first_t
    return report


def _by_id(frames: np.ndarray) -> dict[int, Any]:
    """Frames grouped by id as ``rig.analysis.frames.FrameArrays`` (data frames only), in one
    stable sort (radix sort for 11-bit ids) rather than a pass per id."""
    from rig.analysis.frames import FrameArrays
    from rig.recording.reader import FRAME_FLAGS

    bad = FRAME_FLAGS["is_error_frame"] | FRAME_FLAGS["is_remote_frame"]
    flagged = (frames["flags"] & bad) != 0
    if flagged.any():
        frames = frames[~flagged]
    ids = frames["arbitration_id"]
    if len(ids) == 0:
        return {}
    keys = ids.astype(np.uint16) if int(ids.max()) < 65536 else ids
    order = np.argsort(keys, kind="stable")
    ids_sorted = ids[order]
    timestamps = frames["timestamp"][order]
    data = frames["data"][order]
    uniq, starts = np.unique(ids_sorted, return_index=True)
    ends = [*starts[1:].tolist(), len(ids_sorted)]
    return {
        arb: FrameArrays(arb, timestamps[a:b], data[a:b])
        for arb, a, b in zip(uniq.tolist(), starts.tolist(), ends)
    }


def _slices(group: list[np.ndarray], dt_s: float) -> list[list[np.ndarray]]:
    frames = np.concatenate(group)
    t = frames["timestamp"]
    edges = np.arange(t[0], t[-1] + dt_s, dt_s)
    idx = np.searchsorted(t, edges[1:], side="left")
    return [[part] for part in np.split(frames, idx) if len(part)]


def _replay_device_channels(
    rec: RecordingReader,
    view: Any,
    lo: float | None,
    hi: float | None,
    display_hz: float | None,
    report: ReplayReport,
) -> tuple[float | None, float | None]:
    """No raw frames: show the decoded ``/devices/*`` channels (slower, JSON)."""
    from rig.view.liveview import ORBIT_DEVICE, ORBIT_ENTITY, SERIES

    first: float | None = None
    last: float | None = None
    for topic in rec.device_topics():
        device = topic[len(DEVICE_TOPIC_PREFIX) :]
        wanted = SERIES.get(device, ())
        if not wanted and device != ORBIT_DEVICE:
            continue
        rows = [m for _, batch in rec.message_batches(topic) for m in batch]
        t = np.array([r.get("t_s", math.nan) for r in rows], dtype=float)
        keep = np.isfinite(t)
        if lo is not None:
            keep &= t >= lo
        if hi is not None:
            keep &= t <= hi
        t = t[keep]
        if not t.size:
            continue
        first = float(t[0]) if first is None else min(first, float(t[0]))
        last = float(t[-1]) if last is None else max(last, float(t[-1]))
        sel = _decimate(t.size, _rate(t), display_hz)
        kept_rows = [r for r, k in zip(rows, keep) if k]

        def column(name: str, kept_rows: list[dict[str, Any]] = kept_rows) -> np.ndarray:
            return np.array(
                [math.nan if r.get(name) is None else r[name] for r in kept_rows], dtype=float
            )

        for entity, name, scale in wanted:
            view.columns(entity, t[sel], column(name)[sel] * scale)
            report.points[entity] = report.points.get(entity, 0) + len(t[sel])
        if device == ORBIT_DEVICE:
            view.orbit(t[sel], column("x_m")[sel] * 1e3, column("y_m")[sel] * 1e3)
            report.points[ORBIT_ENTITY] = report.points.get(ORBIT_ENTITY, 0) + len(t[sel])
    return first, last


def _replay_events(
    messages: dict[str, list[dict[str, Any]]],
    view: Any,
    lo: float | None,
    hi: float | None,
    report: ReplayReport,
) -> None:
    def inside(t: Any) -> bool:
        if not isinstance(t, (int, float)):
            return True
        return (lo is None or t >= lo) and (hi is None or t <= hi)

    for event in messages.get(EVENTS_TOPIC, ()):
        if not inside(event.get("t_s")):
            continue
        fields = {k: v for k, v in event.items() if k not in ("kind", "t_s")}
        view.event(str(event.get("kind", "?")), event.get("t_s"), **fields)
        report.events += 1
    for result in messages.get(STEPS_TOPIC, ()):
        if not inside(result.get("window_end_s")):
            continue
        view.step_result(result)
        report.steps += 1


