"""Live view of a session in the rerun viewer (rerun-sdk 0.41).

One rerun recording stream per session, with the blueprint of :mod:`rig.view.layout` (its
docstring has the table of entities, their sources and units, and how the orbit, the TOB chart
and the step markers are drawn).

It never makes the run fall behind: samples are decimated to ``display_rate_hz`` per series
(device time), buffered in bounded lists and sent with ``rr.send_columns`` a few times a
second. Sample batches (the columnar path of an accelerated session, one per device and 10 ms
chunk) are only queued when they arrive, and decimated in bulk, device by device in the order
of arrival, when the view next sends or takes a single sample. Any failure of rerun only warns
(once) and turns the view off; the run and the recording go on.

Sinks: ``spawn`` (a viewer window, where there is a display), ``rrd`` (a file), ``serve``
(a rerun server hosting gRPC and the web viewer bound to 127.0.0.1 only; the SDK's own
``serve_grpc`` binds every interface, so the ``rerun`` CLI is started with ``--bind``: see
:mod:`rig.view.serve`).
"""

from __future__ import annotations

import logging
import math
import os
import subprocess
import threading
import time
import uuid
import warnings
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from rig.values import EPOCH_THRESHOLD_S, ROP_INTERVAL_S, ROP_WINDOW_S, TrailingRop
from rig.view.charts import StackCurve, whirl_um
from rig.view.layout import (
    EVENT_LEVELS,
    EVENTS_ENTITY,
    MARKED_SERIES,
    ORBIT_COLOUR,
    ORBIT_DEVICE,
    ORBIT_ENTITY,
    ORBIT_POINT_FRACTION,
    ORBIT_WINDOW_S,
    ROP_ENTITY,
    SERIES,
    STEP_MARKS,
    TIMELINE,
    WHIRL_ENTITY,
    as_number,
    blueprint,
    default_clearance_mm,
    event_text,
    log_clearance,
    log_static,
    log_tob_chart,
)
from rig.view.serve import has_display, start_server, stop_server

log = logging.getLogger(__name__)


def _fields_shown(device: str) -> tuple[str, ...]:
    """The sample fields the live view reads of ``device``'s samples."""
    if device == ORBIT_DEVICE:
        return ("t_s", "x_m", "y_m")
    fields = ["t_s", *(field for _, field, _ in SERIES.get(device, ()))]
    if device == "lvdt":
        fields.append("position_m")
    return tuple(dict.fromkeys(fields))


def _joined_columns(device: str, batches: list[Any]) -> dict[str, np.ndarray]:
    """The columns of ``batches`` the live view reads (:func:`_fields_shown`), each joined
    in order into one float64 array (batches of the compiled decoder's rows, all of one
    layout: their float matrices joined once)."""
    fields = _fields_shown(device)
    rows = [b.rows() for b in batches]
    first = rows[0]
    if first is not None and all(r is not None and r[2] is first[2] for r in rows):
        spots = [first[2].get(name) for name in fields]
        if all(spot is not None and spot[0] == "f" for spot in spots):
            floats = (first[0] if len(rows) == 1
                      else np.concatenate([r[0] for r in rows], axis=1))  # type: ignore[index]
            return {name: floats[spot[1]]  # type: ignore[index]
                    for name, spot in zip(fields, spots)}
    return {name: np.concatenate([np.asarray(b[name], dtype=np.float64) for b in batches])
            for name in fields}


def _finite_in_order(times: np.ndarray) -> bool:
    """Whether ``times`` are finite and never decrease (what :func:`_kept` needs)."""
    return bool(np.isfinite(times).all()) and bool((times[1:] >= times[:-1]).all())


def _kept(times: np.ndarray, next_t: float, min_dt: float) -> np.ndarray:
    """The indices the per-sample decimation keeps of ``times`` (finite, in order), from a
    series whose next point is due at ``next_t``: sample ``i`` is kept when ``t[i] >=
    next_t``, and then the next is due at ``t[i] + min_dt`` (each jump found by bisection,
    with the same float sums)."""
    n = times.shape[0]
    k = int(np.searchsorted(times, next_t, side="left"))
    if min_dt <= 0.0:
        return np.arange(k, n)
    jump = np.searchsorted(times, times + min_dt, side="left").tolist()
    kept = []
    while k < n:
        kept.append(k)
        j = jump[k]
        k = j if j > k else k + 1
    return np.array(kept, dtype=np.intp)


class _Series:
    """Bounded buffer of one scalar series, decimated in device time."""

    __slots__ = ("times", "values", "min_dt", "next_t", "limit")

    def __init__(self, min_dt: float, limit: int) -> None:
        self.times: list[float] = []
        self.values: list[float] = []
        self.min_dt = min_dt
        self.next_t = -math.inf
        self.limit = limit


class LiveView:
    """Shows a session live in rerun (see the module docstring).

    Args:
        name: the session name (rerun recording name).
        sink: ``auto`` (spawn where there is a display, else ``rrd`` if ``rrd_path`` is
            given, else nothing), ``spawn``, ``rrd``, ``serve`` or ``none``.
        rrd_path: the ``.rrd`` file for the ``rrd`` sink.
        grpc_port, web_port: ports of the ``serve`` sink (127.0.0.1).
        display_rate_hz: at most this many points per second of device time per series
            (None: every sample).
        send_interval_s: send buffered samples this often (wall time).
        max_buffered: points buffered per series at most (older ones are dropped).
        clearance_mm: the borehole clearance drawn around the orbit (None: rig.yaml's
            ``borehole.clearance_m``; 0: none). :meth:`set_clearance` changes it.
    """

    def __init__(
        self,
        name: str = "session",
        *,
        sink: str = "auto",
        rrd_path: str | os.PathLike[str] | None = None,
        grpc_port: int = 9876,
        web_port: int = 9090,
        display_rate_hz: float | None = 200.0,
        send_interval_s: float = 0.25,
        max_buffered: int = 20000,
        application_id: str = "aberdeen_rig",
        clearance_mm: float | None = None,
    ) -> None:
        self.name = name
        self.enabled = True
        self.warning: str | None = None
        self._min_dt = 0.0 if not display_rate_hz else 1.0 / float(display_rate_hz)
        self._send_interval_s = send_interval_s
        self._max_buffered = max_buffered
        self._series: dict[str, _Series] = {}
        self._orbit = _Series(self._min_dt, max_buffered)
        self._orbit_y: list[float] = []
        self._rop_estimator = TrailingRop(ROP_WINDOW_S, self.rop_interval_s)
        self._curves: dict[Any, StackCurve] = {}
        #: what each entity of the TOB chart was last logged with (:func:`log_tob_chart`)
        self._chart_logged: dict[str, Any] = {}
        #: the last chunk sent of each series (times, values): step markers take their height
        self._recent: dict[str, tuple[np.ndarray, np.ndarray]] = {}
        self._whirl_tail = (np.zeros(0), np.zeros((0, 2)))
        self.clearance_mm = default_clearance_mm() if clearance_mm is None else clearance_mm
        self._last_send = time.monotonic()
        self._last_t = 0.0
        #: the timeline's kind, fixed by the first time seen (:meth:`_time_kind`): a
        #: ``timestamp`` for epoch seconds (a real bus), else a ``duration``
        self._timestamps: bool | None = None
        self._t0: float | None = None
        self._session_row: str | None = None
        #: on a real bus the samples arrive on the Notifier's thread and events on the
        #: engine's: one lock over the buffers and what is sent
        self._lock = threading.RLock()
        #: batches queued by :meth:`watch`'s ``on_batch`` as ``(device, batch)``, in order of
        #: arrival, and the gate updates of the devices watched (see :meth:`_take_queued`)
        self._queued: list[tuple[str, Any]] = []
        self._gates: dict[str, list[Any]] = {}
        self._server: subprocess.Popen[bytes] | None = None
        self.url: str | None = None
        self.sink = sink
        try:
            import rerun as rr

            self._rr = rr
            self._rec = rr.RecordingStream(application_id, recording_id=str(uuid.uuid4()))
            self._rec.send_recording_name(name) if hasattr(
                self._rec, "send_recording_name"
            ) else None
            self._open_sink(sink, rrd_path, grpc_port, web_port)
            if self.enabled:
                log_static(self._rr, self._rec, self.clearance_mm)
        except Exception as err:
            self._fail(err)

    # -- setup -------------------------------------------------------------------------------
    def _open_sink(self, sink: str, rrd_path: Any, grpc_port: int, web_port: int) -> None:
        bp = blueprint(self.clearance_mm or None)
        if sink == "auto":
            sink = "spawn" if has_display() else ("rrd" if rrd_path else "none")
        self.sink = sink
        if sink == "spawn":
            self._rec.spawn(default_blueprint=bp)
        elif sink == "rrd":
            if not rrd_path:
                raise ValueError("the rrd sink needs a file (--rrd PATH)")
            Path(rrd_path).parent.mkdir(parents=True, exist_ok=True)
            self._rec.save(str(rrd_path), default_blueprint=bp)
        elif sink == "serve":
            self._server, self.url, self.web_url = start_server(grpc_port, web_port)
            self._rec.connect_grpc(self.url, default_blueprint=bp)
        elif sink == "none":
            self.enabled = False
        else:
            raise ValueError(
                f"unknown live-view sink {sink!r} (expected auto, spawn, rrd, serve, none)"
            )

    def set_clearance(self, clearance_mm: float | None) -> None:
        """Draw this borehole clearance (mm) around the orbit (e.g. from a recording's
        rig.yaml); None or 0 keeps the current one."""
        if clearance_mm and clearance_mm != self.clearance_mm:
            self.clearance_mm = clearance_mm
            if self.enabled:
                try:
                    log_clearance(self._rr, self._rec, self.clearance_mm)
                except Exception as err:
                    self._fail(err)

    def _fail(self, err: BaseException) -> None:
        if self.warning is None:
            self.warning = f"live view off: {type(err).__name__}: {err}"
            warnings.warn(self.warning, RuntimeWarning, stacklevel=3)
            log.warning(self.warning)
        self.enabled = False

    # -- live samples ------------------------------------------------------------------------
    def sample(self, device: str, sample: Any) -> None:
        """One decoded driver sample (any device; unknown devices are ignored): what
        :meth:`sample_columns` does with a batch of one."""
        if not self.enabled:
            return
        try:
            columns = {name: [getattr(sample, name)] for name in _fields_shown(device)}
        except Exception as err:
            self._fail(err)
            return
        self.sample_columns(device, columns)

    #: queued batches at most before they are decimated whatever the wall clock says
    MAX_QUEUED = 4096

    def _queue(self, device: str, batch: Any, last_t: float) -> None:
        """Queue a batch (its samples are shown in order, as :meth:`sample_columns` would
        show them now); ``last_t`` (its last sample time) is the view's newest time at once."""
        if not self.enabled:
            return
        with self._lock:
            try:
                queued = self._queued
                queued.append((device, batch))
                self._last_t = last_t
                if len(queued) >= self.MAX_QUEUED:
                    self._take_queued()
                if time.monotonic() - self._last_send >= self._send_interval_s:
                    self.send()
            except Exception as err:
                self._fail(err)

    def _take_queued(self) -> None:
        """Decimate the queued batches into the series buffers: per device, its batches
        joined in order of arrival (a device's series, orbit or ROP estimate depend on its
        own samples only, so the devices' order among each other does not matter), then the
        device's gates updated. The view's newest time stays that of the last arrival."""
        queued = self._queued
        if not queued:
            return
        self._queued = []
        by_device: dict[str, list[Any]] = {}
        for device, batch in queued:
            by_device.setdefault(device, []).append(batch)
        last_t = self._last_t
        try:
            for device, batches in by_device.items():
                columns = _joined_columns(device, batches)
                if not self._add_arrays(device, columns):
                    self._add_columns(device, {k: v.tolist() for k, v in columns.items()})
                for update in self._gates.get(device, ()):
                    update()
        finally:
            self._last_t = last_t

    def _add_arrays(self, device: str, columns: Mapping[str, np.ndarray]) -> bool:
        """:meth:`_add_columns` on arrays, the decimation done by :func:`_kept` (the same
        points); False (nothing done) unless the times are finite and in order."""
        times = columns["t_s"]
        if not _finite_in_order(times):
            return False
        if device == ORBIT_DEVICE:
            orbit = self._orbit
            kept = _kept(times, orbit.next_t, orbit.min_dt)
            if len(kept):
                orbit.next_t = float(times[kept[-1]]) + orbit.min_dt
                self._extend(orbit, times[kept].tolist(), (columns["x_m"][kept] * 1e3).tolist())
                ys = self._orbit_y
                ys.extend((columns["y_m"][kept] * 1e3).tolist())
                if len(ys) > orbit.limit:
                    del ys[: len(ys) - orbit.limit]
        else:
            same: dict[tuple[float, float], np.ndarray] = {}  # a device's series keep alike
            for entity, field, scale in SERIES.get(device, ()):
                series = self._series.get(entity)
                if series is None:
                    series = self._series[entity] = _Series(self._min_dt, self._max_buffered)
                key = (series.next_t, series.min_dt)
                if key not in same:
                    same[key] = _kept(times, series.next_t, series.min_dt)
                kept = same[key]
                if len(kept):
                    series.next_t = float(times[kept[-1]]) + series.min_dt
                    self._extend(series, times[kept].tolist(),
                                 (columns[field][kept] * scale).tolist())
            if device == "lvdt":
                for t, position in zip(times.tolist(), columns["position_m"].tolist()):
                    self._rop(t, position)
        return True

    @staticmethod
    def _extend(series: _Series, times: list[float], values: list[float]) -> None:
        """:meth:`_append` of each point, in order (the same buffer at the end)."""
        series.times.extend(times)
        series.values.extend(values)
        if len(series.times) > series.limit:
            drop = len(series.times) - series.limit
            del series.times[:drop], series.values[:drop]

    def sample_callback(self, device: str) -> Any:
        """A callback for ``driver.subscribe(...)`` showing ``device``'s samples.

        A sample earlier than the next one any of the device's series takes (decimation to
        ``display_rate_hz``) is dropped at once, before :meth:`sample` (most of a 1 kHz
        device's samples); the LVDT's all go through (the ROP estimate takes every one)."""
        return self._callbacks(device)[0]

    def watch(self, driver: Any, device: str) -> Any:
        """Show ``driver``'s samples as ``device``: :meth:`sample_callback` and its ``on_batch``
        twin (the same samples shown, in order; of a batch, only the samples the decimation
        takes are made into sample objects), sharing one decimation. Returns the unsubscribe."""
        show, show_batch = self._callbacks(device)
        return driver.subscribe(show, on_batch=show_batch)

    def _callbacks(self, device: str) -> tuple[Any, Any]:
        if device == "lvdt" or not self._min_dt:
            def show(sample: Any) -> None:
                self.sample(device, sample)

            def show_all(batch: Any) -> None:
                self._queue(device, batch, float(batch["t_s"][-1]))

            return show, show_all
        entities = [entity for entity, _, _ in SERIES.get(device, ())]
        gate = [-math.inf]
        queue = self._queue

        known: list[_Series] = []  # the device's series, once they all exist (never removed)

        def update_gate() -> None:
            if device == ORBIT_DEVICE:
                gate[0] = self._orbit.next_t
                return
            if not known:
                series = [self._series.get(e) for e in entities]
                if None in series or not series:
                    gate[0] = -math.inf
                    return
                known.extend(s for s in series if s is not None)
            gate[0] = min([s.next_t for s in known])

        def show_decimated(sample: Any) -> None:
            t = sample.t_s
            if t < gate[0] and not self._queued:
                self._last_t = t
                return
            self.sample(device, sample)
            update_gate()

        def show_batch(batch: Any) -> None:
            last = float(batch["t_s"][-1])
            if last < gate[0]:  # none of them (the gate may lag: queued ones are not counted)
                self._last_t = last
                return
            queue(device, batch, last)

        self._gates.setdefault(device, []).append(update_gate)
        return show_decimated, show_batch

    def sample_columns(self, device: str, columns: Mapping[str, list[Any]]) -> None:
        """:meth:`sample` of each sample of a batch's column lists, in order, without sample
        objects (each series decimated as there, its points the same)."""
        if not self.enabled:
            return
        with self._lock:
            try:
                if self._queued:  # the batches before these samples first
                    self._take_queued()
                if self._add_columns(device, columns) and (
                        time.monotonic() - self._last_send >= self._send_interval_s):
                    self.send()
            except Exception as err:
                self._fail(err)

    def _add_columns(self, device: str, columns: Mapping[str, list[Any]]) -> bool:
        """The decimation of :meth:`sample_columns` (under the lock); False for no samples."""
        times = columns["t_s"]
        if not times:
            return False
        if device == ORBIT_DEVICE:
            orbit, ys = self._orbit, self._orbit_y
            for t, x, y in zip(times, columns["x_m"], columns["y_m"]):
                if t >= orbit.next_t:
                    orbit.next_t = t + orbit.min_dt
                    self._append(orbit, t, x * 1e3)
                    ys.append(y * 1e3)
                    if len(ys) > orbit.limit:
                        del ys[: len(ys) - orbit.limit]
        else:
            for entity, field, scale in SERIES.get(device, ()):
                series = self._series.get(entity)
                if series is None:
                    series = self._series[entity] = _Series(self._min_dt,
                                                            self._max_buffered)
                next_t, min_dt, append = series.next_t, series.min_dt, self._append
                for t, value in zip(times, columns[field]):
                    if t >= next_t:
                        next_t = t + min_dt
                        series.next_t = next_t
                        append(series, t, value * scale)
            if device == "lvdt":
                for t, position in zip(times, columns["position_m"]):
                    self._rop(t, position)
        self._last_t = times[-1]
        return True

    @staticmethod
    def _append(series: _Series, t: float, value: float) -> None:
        series.times.append(t)
        series.values.append(value)
        if len(series.times) > series.limit:
            drop = len(series.times) - series.limit
            del series.times[:drop], series.values[:drop]

    def _rop(self, t: float, position_m: float) -> None:
        value = self._rop_estimator.add(t, position_m)
        if value is not None:
            series = self._series.get(ROP_ENTITY)
            if series is None:
                series = self._series[ROP_ENTITY] = _Series(0.0, self._max_buffered)
            self._append(series, t, value)

    @property
    def rop_interval_s(self) -> float:
        """How often the ROP curve gets a point (the replay uses the same)."""
        return max(self._min_dt, ROP_INTERVAL_S)

    def send(self) -> None:
        """Send what is buffered (called by :meth:`sample` a few times a second)."""
        if not self.enabled:
            return
        with self._lock:
            self._send()

    def _send(self) -> None:
        self._last_send = time.monotonic()
        try:
            self._take_queued()
            for entity, series in self._series.items():
                if series.times:
                    self.columns(entity, series.times, series.values)
                    series.times, series.values = [], []
            if self._orbit.times:
                self.orbit(self._orbit.times, self._orbit.values, self._orbit_y)
                self._orbit.times, self._orbit.values, self._orbit_y = [], [], []
        except Exception as err:
            self._fail(err)

    flush = send  # the runner's sink API: flush() at step boundaries

    # -- columns (live and replay) -----------------------------------------------------------
    def columns(
        self,
        entity: str,
        times_s: Sequence[float] | np.ndarray,
        values: Sequence[float] | np.ndarray,
    ) -> None:
        """A scalar series as one ``send_columns`` call (display units)."""
        if not self.enabled or len(times_s) == 0:
            return
        rr = self._rr
        try:
            times = np.asarray(times_s, dtype=np.float64)
            scalars = np.asarray(values, dtype=np.float64)
            rr.send_columns(
                entity,
                indexes=[self._time_column(times)],
                columns=rr.Scalars.columns(scalars=scalars),
                recording=self._rec,
            )
            self._recent[entity] = (times, scalars)
        except Exception as err:
            self._fail(err)

    def _value_at(self, entity: str, t: float) -> float | None:
        """The series' value at ``t`` from its last chunk sent (nearest end outside it)."""
        recent = self._recent.get(entity)
        if recent is None or not len(recent[0]):
            return None
        times, values = recent
        ok = np.isfinite(values)
        if not ok.any():
            return None
        value = float(np.interp(t, times[ok], values[ok]))
        return value if math.isfinite(value) else None

    def orbit(
        self,
        times_s: Sequence[float] | np.ndarray,
        x_mm: Sequence[float] | np.ndarray,
        y_mm: Sequence[float] | np.ndarray,
    ) -> None:
        """BHA lateral positions (mm), one point per time (drawn with y up)."""
        if not self.enabled or len(times_s) == 0:
            return
        rr = self._rr
        try:
            xy = np.column_stack(
                [np.asarray(x_mm, dtype=np.float32), -np.asarray(y_mm, dtype=np.float32)]
            )
            radius = ORBIT_POINT_FRACTION * (self.clearance_mm or 1.0)
            rr.send_columns(
                ORBIT_ENTITY,
                indexes=[self._time_column(np.asarray(times_s, dtype=np.float64))],
                columns=rr.Points2D.columns(
                    positions=xy,
                    radii=np.full(len(xy), radius, dtype=np.float32),
                    colors=np.tile(np.array(ORBIT_COLOUR, dtype=np.uint8), (len(xy), 1)),
                ),
                recording=self._rec,
            )
            self._whirl(np.asarray(times_s, dtype=np.float64), xy.astype(np.float64))
        except Exception as err:
            self._fail(err)

    def _whirl(self, t: np.ndarray, xy: np.ndarray) -> None:
        """The orbit less its running mean over the last ORBIT_WINDOW_S, in um."""
        um, self._whirl_tail = whirl_um(self._whirl_tail, t, xy, ORBIT_WINDOW_S)
        radius = -1.5  # UI points: the whirl's scale is not known beforehand
        self._rr.send_columns(
            WHIRL_ENTITY,
            indexes=[self._time_column(t)],
            columns=self._rr.Points2D.columns(
                positions=um.astype(np.float32),
                radii=np.full(len(t), radius, dtype=np.float32),
                colors=np.tile(np.array(ORBIT_COLOUR, dtype=np.uint8), (len(t), 1)),
            ),
            recording=self._rec,
        )

    # -- the timeline and the session -------------------------------------------------------
    def _time_kind(self, first_s: float) -> bool:
        """True for a timestamp timeline: fixed once, by the first time seen (a rerun timeline
        has one kind), epoch seconds (:data:`EPOCH_THRESHOLD_S` on) giving timestamps."""
        if self._timestamps is None:
            self._timestamps = bool(first_s >= EPOCH_THRESHOLD_S)
            self._t0 = float(first_s)
            if self._session_row is not None:
                self._log_session_row(float(first_s))
        return self._timestamps

    def _time_column(self, times: np.ndarray) -> Any:
        """The ``time`` index of a ``send_columns`` call (see :meth:`_time_kind`)."""
        if len(times) and self._time_kind(float(times[0])):
            return self._rr.TimeColumn(TIMELINE, timestamp=times)
        return self._rr.TimeColumn(TIMELINE, duration=times)

    def _set_time(self, t: float) -> None:
        if self._time_kind(t):
            self._rec.set_time(TIMELINE, timestamp=t)
        else:
            self._rec.set_time(TIMELINE, duration=t)

    def _shown_time(self, t: float) -> float:
        """An event row's time: as is on a duration timeline, from the first time seen on a
        timestamp timeline (the row's date is the timeline's)."""
        return t - (self._t0 or 0.0) if self._timestamps else t

    def show_session(self, properties: Mapping[str, Any]) -> None:
        """The session's properties (rig, protocol, bit, rock, operator, ...): the
        recording's ``session`` property and the first row of the event log (at the first
        time seen, since the timeline's kind is fixed by it)."""
        if not self.enabled:
            return
        try:
            shown = {str(k): str(v) for k, v in properties.items() if v not in (None, "")}
            if not shown:
                return
            self._rec.send_property("session", self._rr.AnyValues(**shown))  # type: ignore[arg-type]
            self._session_row = "session: " + ", ".join(f"{k} {v}" for k, v in shown.items())
            if self._timestamps is not None:
                self._log_session_row(self._last_t if self._t0 is None else self._t0)
        except Exception as err:
            self._fail(err)

    def _log_session_row(self, t: float) -> None:
        row, self._session_row = self._session_row, None
        if row is None:
            return
        self._set_time(t)
        self._rec.log(EVENTS_ENTITY, self._rr.TextLog(row, level="INFO"))

    # -- run events and step results --------------------------------------------------------
    def event(self, kind: str, t_s: float | None = None, **fields: Any) -> None:
        """One run event: a row of the event log at its time; step starts and ends are also
        marked on the time-series panels."""
        if not self.enabled:
            return
        with self._lock:
            self._event(kind, t_s, fields)

    def _event(self, kind: str, t_s: float | None, fields: Mapping[str, Any]) -> None:
        try:
            rr = self._rr
            if kind in STEP_MARKS:
                self.send()  # the series up to now: the markers take their height from them
            t = self._last_t if t_s is None else float(t_s)
            self._set_time(t)
            level = EVENT_LEVELS.get(kind, "INFO")
            text = f"{self._shown_time(t):8.2f} s  {event_text(kind, fields)}"
            self._rec.log(EVENTS_ENTITY, rr.TextLog(text, level=level))
            if kind in STEP_MARKS:
                self._mark_step(kind, t)
            if kind in ("step_done", "run_ended", "interlock_tripped"):
                self.send()
        except Exception as err:
            self._fail(err)

    def _mark_step(self, kind: str, t: float) -> None:
        suffix = STEP_MARKS[kind][0]
        for entity in MARKED_SERIES:
            value = self._value_at(entity, t)
            if value is not None:
                self._rec.log(f"{entity}/{suffix}", self._rr.Scalars(value))

    def step_result(self, result: Mapping[str, Any]) -> None:
        """One finished step: a row of the event log, and its stack's TOB-vs-bottom-speed
        curve grows by a point (the chart is drawn again, whole, at the step's time)."""
        if not self.enabled:
            return
        with self._lock:
            self._step_result(result)

    def _step_result(self, result: Mapping[str, Any]) -> None:
        try:
            rr = self._rr
            speed = as_number(result.get("bottom_speed_mean_rpm"))
            tob = as_number(result.get("tob_mean_Nm"))
            stack = result.get("stack_index", result.get("n_disks", 0))
            t = result.get("window_end_s")
            self._set_time(self._last_t if t is None else float(t))
            wob = as_number(result.get("wob_mean_N", result.get("wob_nominal_N")))
            when = self._last_t if t is None else float(t)
            text = f"{self._shown_time(when):8.2f} s  result stack {stack}: {speed:.2f} rpm, TOB {tob:.2f} N m"
            if math.isfinite(wob):
                text += f", WOB {wob / 1e3:.2f} kN"
            self._rec.log(EVENTS_ENTITY, rr.TextLog(text, level="INFO"))
            if math.isfinite(speed) and math.isfinite(tob):
                curve = self._curves.setdefault(stack, StackCurve())
                curve.points.append((speed, tob))
                nominal = as_number(result.get("wob_nominal_N"))
                curve.wob_N = nominal if math.isfinite(nominal) else wob
                n_disks = result.get("n_disks")
                curve.n_disks = n_disks if isinstance(n_disks, int) else None
                log_tob_chart(self._rr, self._rec, self._curves, self._chart_logged)
            self.send()
        except Exception as err:
            self._fail(err)

    def close(self) -> None:
        """Send what is left and close the sink (the serve sink's server stops). Idempotent."""
        try:
            if self.enabled:
                self.send()
                self._rec.flush()
                self._rec.disconnect()
        except Exception as err:
            self._fail(err)
        finally:
            self.enabled = False
            server, self._server = self._server, None
            stop_server(server)

    def __enter__(self) -> "LiveView":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
