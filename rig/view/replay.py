"""Replaying a recording: to the rerun viewer / an .rrd file, or back onto a CAN bus.

To rerun: the raw frames are read in batches (``RecordingReader.frame_batches``), decoded for
all frames of a time window at once with the analysis layer's vectorised DBC decoder
(``rig.analysis.frames``, calibration from the rig config attached to the recording, else
``config/rig.yaml``), and sent with ``rr.send_columns`` to the same entities as the live view
(:mod:`rig.view.liveview`); run events and step results come from ``/events`` and
``/results/steps``, each sent after the data up to its time (so a paced replay shows them as
they happened, and step markers find their series). A recording without raw frames is shown
from its ``/devices/*`` channels.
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


def _rop_estimator(view: Any) -> Any:
    """One trailing-ROP estimator for the whole replay (a paced replay decodes 0.1 s at a
    time, shorter than the ROP window: a fresh estimator per slice never gave a value)."""
    from rig.values import ROP_INTERVAL_S, ROP_WINDOW_S, TrailingRop

    return TrailingRop(ROP_WINDOW_S, float(getattr(view, "rop_interval_s", ROP_INTERVAL_S)))


def _send_channels(
    view: Any,
    ch: Any,
    display_hz: float | None,
    report: ReplayReport,
    rop_estimator: Any = None,
) -> None:
    """One decoded slice to the view; ``rop_estimator`` carries the ROP across slices (None:
    a fresh one for this slice alone)."""
    from rig.view.layout import ORBIT_ENTITY, ROP_ENTITY, RPM_PER_RAD_S

    if rop_estimator is None:
        rop_estimator = _rop_estimator(view)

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
    t_rop: list[float] = []
    rop: list[float] = []
    for t, x in zip(ch.lvdt_t_s.tolist(), ch.lvdt_position_m.tolist()):
        value = rop_estimator.add(t, x)
        if value is not None:
            t_rop.append(t)
            rop.append(value)
    if t_rop:
        view.columns(ROP_ENTITY, np.asarray(t_rop), np.asarray(rop))
        report.points[ROP_ENTITY] = report.points.get(ROP_ENTITY, 0) + len(t_rop)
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
    from rig.view.liveview import LiveView  # noqa: F401 - the view modules load before the clock starts

    wall0 = time.monotonic()
    report = ReplayReport()
    with open_recording(path) as rec:
        t0, lo, hi = _time_bounds(rec, start_s, end_s)
        first_t: float | None = None
        last_t: float | None = None
        wanted: dict[str, list[dict[str, Any]]] = {
            t: [] for t in (EVENTS_TOPIC, STEPS_TOPIC) if t in rec.channels
        }
        if hasattr(view, "show_session"):
            from rig.recording.metadata import session_properties

            view.show_session(session_properties(rec.metadata()))
        feed = _EventFeed(wanted, view, lo, hi, report)
        rop_estimator = _rop_estimator(view)
        if rec.has_frames():
            raw, db = recording_config(rec)
            _set_clearance(view, raw)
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
                    _send_channels(view, channels, display_rate_hz, report, rop_estimator)
                    feed.until(float(frames["timestamp"][-1]))
        else:
            first_t, last_t = _replay_device_channels(rec, view, lo, hi, display_rate_hz, report)
            for topic in wanted:
                wanted[topic].extend(m for _, m in rec.messages(topic))
        feed.until(math.inf)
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
    from rig.view.layout import ORBIT_DEVICE, ORBIT_ENTITY, SERIES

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


def _set_clearance(view: Any, rig_raw: Any) -> None:
    """The borehole clearance of the recording's rig config, if it has one."""
    from rig.view.layout import orbit_clearance_mm

    if hasattr(view, "set_clearance"):
        view.set_clearance(orbit_clearance_mm(rig_raw if isinstance(rig_raw, dict) else None))


class _EventFeed:
    """Sends run events and step results in time order, each once the data up to its time has
    been sent (``until(t)``). ``messages`` are the topics' lists, still being filled by the
    one pass over the file; events are timed by ``t_s``, step results by ``window_end_s``."""

    def __init__(
        self,
        messages: dict[str, list[dict[str, Any]]],
        view: Any,
        lo: float | None,
        hi: float | None,
        report: ReplayReport,
    ) -> None:
        self._messages = messages
        self._taken = dict.fromkeys(messages, 0)
        self._pending: list[tuple[float, int, str, dict[str, Any]]] = []
        self._seq = 0
        self._view, self._lo, self._hi, self._report = view, lo, hi, report

    def _inside(self, t: Any) -> bool:
        if not isinstance(t, (int, float)):
            return True
        return (self._lo is None or t >= self._lo) and (self._hi is None or t <= self._hi)

    def until(self, t: float) -> None:
        for topic, items in self._messages.items():
            key = "t_s" if topic == EVENTS_TOPIC else "window_end_s"
            for item in items[self._taken[topic] :]:
                when = item.get(key)
                if not self._inside(when):
                    continue
                when = float(when) if isinstance(when, (int, float)) else -math.inf
                self._pending.append((when, self._seq, topic, item))
                self._seq += 1
            self._taken[topic] = len(items)
        self._pending.sort(key=lambda p: (p[0], p[1]))
        due = 0
        while due < len(self._pending) and self._pending[due][0] <= t:
            _, _, topic, item = self._pending[due]
            self._send(topic, item)
            due += 1
        del self._pending[:due]

    def _send(self, topic: str, item: dict[str, Any]) -> None:
        if topic == EVENTS_TOPIC:
            fields = {k: v for k, v in item.items() if k not in ("kind", "t_s")}
            self._view.event(str(item.get("kind", "?")), item.get("t_s"), **fields)
            self._report.events += 1
        else:
            self._view.step_result(item)
            self._report.steps += 1


