"""Live view of a session in the rerun viewer (rerun-sdk 0.41).

One rerun recording stream per session, with a blueprint laid out for the TOB experiment:
top and bottom speed, TOB and WOB, spindle position and ROP, the eddy-probe orbit (x-y, the
last 2 s), the TOB-vs-bottom-speed curves (one per disk stack, growing as steps finish) and
the event log. Entities (timeline ``time``: device sample time; a duration from 0 in an
accelerated simulated session, a timestamp (UTC) when the times are epoch seconds, as on a real
bus, so the viewer shows the date and time of day rather than decades of duration; event rows
then say seconds since the first time seen):

=========================  =====================================  ======
entity                     from                                   unit
=========================  =====================================  ======
``speed/top``              top_encoder ``speed_rad_s``            rpm
``speed/bottom``           bottom_encoder ``speed_rad_s``         rpm
``speed/motor``            motor ``speed_rad_s``                  rpm
``load/tob``               dynamometer ``mz_Nm``                  N m
``load/wob``               dynamometer ``fz_N``                   kN
``load/motor_torque``      motor ``torque_Nm``                    N m
``spindle/position``       lvdt ``position_m``                    mm
``spindle/rop``            slope of the position over 1 s         m/h
``orbit/bha``              eddy_probes ``x_m``, ``-y_m``          mm
``orbit/clearance``        rig.yaml ``borehole.clearance_m``      mm
``whirl/bha``              the orbit less its mean of the last    um
                           ``ORBIT_WINDOW_S`` (the whirl alone)
``tob_vs_speed/stack_<i>`` step results (bottom speed, TOB)       chart
``events``                 run events and step results            text
``<series>/step_start``    ``step_started`` events (markers)      as the series
``<series>/step_end``      ``step_done`` events (markers)         as the series
=========================  =====================================  ======

The session's properties (rig, protocol, bit, rock, operator, ...: :meth:`LiveView.
show_session`) are the recording's ``session`` property (the viewer's recording properties)
and the first row of the event log.

The orbit is drawn with y up (rerun's 2-D y axis points down: y is logged negated, so the
sense of whirl is the true one) inside the borehole clearance circle; the view shows the last
``ORBIT_WINDOW_S`` of points, each a small fraction of the clearance across. The TOB chart is
drawn by :mod:`rig.view.charts` (axes, ticks, a legend with each stack's WOB) and logged
again, whole, at each finished step, so scrubbing the time line shows it grow. Run events
and step markers are logged at their device times on the plots' timeline; checkpoints are
DEBUG rows, hidden by the event log's level filter.

It never makes the run fall behind: samples are decimated to ``display_rate_hz`` per series
(device time), buffered in bounded lists and sent with ``rr.send_columns`` a few times a
second. Any failure of rerun only warns (once) and turns the view off; the run and the
recording go on.

Sinks: ``spawn`` (a viewer window, where there is a display), ``rrd`` (a file), ``serve``
(a rerun server hosting gRPC and the web viewer bound to 127.0.0.1 only; the SDK's own
``serve_grpc`` binds every interface, so the ``rerun`` CLI is started with ``--bind``).
"""

from __future__ import annotations

import logging
import math
import os
import shutil
import signal
import subprocess
import sys
import threading
import time
import uuid
import warnings
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from rig.values import EPOCH_THRESHOLD_S, ROP_INTERVAL_S, ROP_WINDOW_S, TrailingRop
from rig.view.charts import CHART_X_RANGE, CHART_Y_RANGE, StackCurve, circle, tob_chart

log = logging.getLogger(__name__)

RPM_PER_RAD_S = 60.0 / (2.0 * math.pi)
TIMELINE = "time"

#: device -> (entity, sample field, scale to display unit)
SERIES: dict[str, tuple[tuple[str, str, float], ...]] = {
    "top_encoder": (("speed/top", "speed_rad_s", RPM_PER_RAD_S),),
    "bottom_encoder": (("speed/bottom", "speed_rad_s", RPM_PER_RAD_S),),
    "motor": (
        ("speed/motor", "speed_rad_s", RPM_PER_RAD_S),
        ("load/motor_torque", "torque_Nm", 1.0),
    ),
    "dynamometer": (("load/tob", "mz_Nm", 1.0), ("load/wob", "fz_N", 1e-3)),
    "lvdt": (("spindle/position", "position_m", 1e3),),
}
ORBIT_DEVICE = "eddy_probes"
ORBIT_ENTITY = "orbit/bha"
ROP_ENTITY = "spindle/rop"
EVENTS_ENTITY = "events"
CURVES_ORIGIN = "tob_vs_speed"
CLEARANCE_ENTITY = "orbit/clearance"
WHIRL_ENTITY = "whirl/bha"
ORBIT_WINDOW_S = 2.0
#: point radius of the orbit as a fraction of the clearance (scene units, mm)
ORBIT_POINT_FRACTION = 0.012
#: series that get step-boundary markers (each shown in its own panel)
MARKED_SERIES = ("speed/bottom", "load/tob", "load/wob", "spindle/position", "spindle/rop")
#: run event kind -> marker entity suffix, display name, marker shape
STEP_MARKS = {
    "step_started": ("step_start", "step start", "Up"),
    "step_done": ("step_end", "step end", "Down"),
}
_MARK_COLOUR = (40, 40, 40)
_EVENT_LEVELS = {
    "interlock_tripped": "ERROR",
    "paused": "WARN",
    "checkpoint": "DEBUG",
}
#: flags left out of the event log when they have these values
_GOOD_FLAGS = {"settled": True, "tripped": False, "stick_slip": False, "ok": True, "accepted": True}
#: the fields shown in the event log, per event kind (others: all fields)
_EVENT_FIELDS = {
    "run_started": ("session", "operator"),
    "stack_changed": ("stack_index", "n_disks", "wob_nominal_N"),
    "wob_checked": ("stack_index", "wob_static_mean_N", "ok", "accepted"),
    "step_started": ("step_id", "speed_cmd_rpm"),
    "step_settled": ("step_id", "settled", "settle_time_s", "tob_mean_Nm"),
    "step_done": ("step_id", "tob_mean_Nm", "settled", "tripped", "stick_slip"),
    "checkpoint": ("label", "step_id", "done_steps"),
    "run_ended": ("status", "reason", "steps", "settled", "tripped"),
}

#: display name, colour of each series
STYLE: dict[str, tuple[str, tuple[int, int, int]]] = {
    "speed/top": ("top speed (rpm)", (31, 119, 180)),
    "speed/bottom": ("bottom speed (rpm)", (214, 39, 40)),
    "speed/motor": ("motor speed (rpm)", (150, 150, 150)),
    "load/tob": ("TOB (N m)", (44, 160, 44)),
    "load/wob": ("WOB (kN)", (148, 103, 189)),
    "load/motor_torque": ("motor torque (N m)", (140, 86, 75)),
    "spindle/position": ("spindle position (mm)", (23, 190, 207)),
    "spindle/rop": ("ROP (m/h)", (255, 127, 14)),
    "speed/command": ("commanded speed (rpm)", (0, 0, 0)),
}
ORBIT_COLOUR = (148, 103, 189)
CLEARANCE_COLOUR = (110, 110, 110)
STACK_COLOURS = [
    (31, 119, 180),
    (255, 127, 14),
    (44, 160, 44),
    (214, 39, 40),
    (148, 103, 189),
    (140, 86, 75),
    (227, 119, 194),
    (127, 127, 127),
    (188, 189, 34),
    (23, 190, 207),
]


def has_display() -> bool:
    """True where a viewer window can be opened."""
    if sys.platform in ("darwin", "win32"):
        return True
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def blueprint(clearance_mm: float | None = None) -> Any:
    """The experiment's layout (the orbit panel is framed on the clearance circle if known)."""
    import rerun as rr
    import rerun.blueprint as rrb

    orbit_range = rrb.VisibleTimeRanges(
        timeline=TIMELINE,
        start=rr.TimeRangeBoundary.cursor_relative(seconds=-ORBIT_WINDOW_S),
        end=rr.TimeRangeBoundary.cursor_relative(),
    )
    bounds = None
    if clearance_mm:
        r = 1.08 * clearance_mm
        bounds = rrb.VisualBounds2D(x_range=[-r, r], y_range=[-r, r])
    return rrb.Blueprint(
        rrb.Vertical(
            rrb.Horizontal(
                rrb.TimeSeriesView(name="Speed (rpm)", origin="/speed"),
                rrb.TimeSeriesView(name="TOB (N m)", origin="/load/tob"),
                rrb.TimeSeriesView(name="WOB (kN)", origin="/load/wob"),
            ),
            rrb.Horizontal(
                rrb.TimeSeriesView(name="Spindle position (mm)", origin="/spindle/position"),
                rrb.TimeSeriesView(name="ROP (m/h)", origin="/spindle/rop"),
                rrb.Spatial2DView(
                    name=f"BHA orbit x-y (mm, y up) in the clearance, last {ORBIT_WINDOW_S:g} s",
                    origin="/orbit",
                    time_ranges=orbit_range,
                    visual_bounds=bounds,
                ),
                column_shares=[1, 1, 1],
            ),
            rrb.Horizontal(
                rrb.Spatial2DView(
                    name="TOB (N m) vs bottom speed (rpm), one curve per stack",
                    origin=f"/{CURVES_ORIGIN}",
                    visual_bounds=rrb.VisualBounds2D(
                        x_range=list(CHART_X_RANGE), y_range=list(CHART_Y_RANGE)
                    ),
                ),
                rrb.Spatial2DView(
                    name=f"Whirl: orbit about its {ORBIT_WINDOW_S:g}-s mean (um, y up)",
                    origin="/whirl",
                    time_ranges=orbit_range,
                ),
                rrb.TextLogView(
                    name="Events",
                    origin=f"/{EVENTS_ENTITY}",
                    columns=rrb.archetypes.TextLogColumns(
                        # the time is in the body: the time column is too narrow to read
                        timeline_columns=[rrb.encodings.TimelineColumn(TIMELINE, visible=False)],
                        text_log_columns=[
                            rrb.components.TextLogColumn("LogLevel"),
                            rrb.components.TextLogColumn("Body"),
                        ],
                    ),
                    rows=rrb.archetypes.TextLogRows(filter_by_log_level=["INFO", "WARN", "ERROR"]),
                ),
                column_shares=[1, 0.8, 1.3],
            ),
            row_shares=[1, 1, 1.1],
        ),
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
        rrb.TimePanel(state="collapsed", timeline=TIMELINE, play_state="following"),
        collapse_panels=False,
    )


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
            self._log_static()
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
            self.url = self._start_server(grpc_port, web_port)
            self._rec.connect_grpc(self.url, default_blueprint=bp)
        elif sink == "none":
            self.enabled = False
        else:
            raise ValueError(
                f"unknown live-view sink {sink!r} (expected auto, spawn, rrd, serve, none)"
            )

    def _start_server(self, grpc_port: int, web_port: int) -> str:
        """A ``rerun --serve-web --bind 127.0.0.1`` server in its own process group (the
        ``rerun`` script is a wrapper that starts the real binary: the group is stopped
        whole), once its gRPC port accepts connections."""
        exe = _rerun_executable()
        self._server = subprocess.Popen(
            [
                exe,
                "--serve-web",
                "--bind",
                "127.0.0.1",
                "--port",
                str(grpc_port),
                "--web-viewer-port",
                str(web_port),
                "--server-memory-limit",
                "1GiB",
            ],
            stdin=subprocess.DEVNULL,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
            start_new_session=True,
            preexec_fn=_die_with_parent if sys.platform.startswith("linux") else None,
        )
        deadline = time.monotonic() + 20.0
        while not _port_open(grpc_port):
            if self._server.poll() is not None:
                raise RuntimeError(
                    f"the rerun server exited at once (code {self._server.returncode}); "
                    f"is port {grpc_port} or {web_port} in use?"
                )
            if time.monotonic() > deadline:
                self._stop_server()
                raise RuntimeError(
                    f"the rerun server did not listen on 127.0.0.1:{grpc_port} within 20 s"
                )
            time.sleep(0.1)
        self.web_url = (
            f"http://127.0.0.1:{web_port}/?url=rerun%2Bhttp%3A%2F%2F127.0.0.1%3A{grpc_port}%2Fproxy"
        )
        return f"rerun+http://127.0.0.1:{grpc_port}/proxy"

    def _stop_server(self) -> None:
        server, self._server = self._server, None
        if server is None:
            return
        try:
            os.killpg(server.pid, signal.SIGTERM)
        except (ProcessLookupError, PermissionError):
            pass
        try:
            server.wait(5)
        except subprocess.TimeoutExpired:
            try:
                os.killpg(server.pid, signal.SIGKILL)
            except (ProcessLookupError, PermissionError):
                pass
            server.wait(5)

    def _log_static(self) -> None:
        rr, rec = self._rr, self._rec
        if not self.enabled:
            return
        for entity, (label, colour) in STYLE.items():
            rec.log(entity, rr.SeriesLines(names=label, colors=[colour], widths=1.5), static=True)
        for entity in MARKED_SERIES:
            for suffix, label, shape in STEP_MARKS.values():
                rec.log(
                    f"{entity}/{suffix}",
                    rr.SeriesPoints(
                        names=label, colors=[_MARK_COLOUR], markers=[shape], marker_sizes=[6.0]
                    ),
                    static=True,
                )
        # no static row on the events entity: static data there would hide every logged
        # event (static wins over temporal), which left the event log empty
        self._log_clearance()

    def set_clearance(self, clearance_mm: float | None) -> None:
        """Draw this borehole clearance (mm) around the orbit (e.g. from a recording's
        rig.yaml); None or 0 keeps the current one."""
        if clearance_mm and clearance_mm != self.clearance_mm:
            self.clearance_mm = clearance_mm
            if self.enabled:
                try:
                    self._log_clearance()
                except Exception as err:
                    self._fail(err)

    def _log_clearance(self) -> None:
        rr, rec = self._rr, self._rec
        c = self.clearance_mm
        if not c:
            return
        rec.log(
            CLEARANCE_ENTITY,
            rr.LineStrips2D(
                [circle(c)],
                colors=[CLEARANCE_COLOUR],
                radii=[c * 0.006],
                labels=[f"clearance {c:g} mm"],
                show_labels=False,
            ),
            static=True,
        )
        arm = 0.06 * c
        rec.log(
            "orbit/axis",
            rr.LineStrips2D(
                [[[-arm, 0.0], [arm, 0.0]], [[0.0, -arm], [0.0, arm]]],
                colors=[CLEARANCE_COLOUR],
                radii=[c * 0.004],
            ),
            static=True,
        )

    def _fail(self, err: BaseException) -> None:
        if self.warning is None:
            self.warning = f"live view off: {type(err).__name__}: {err}"
            warnings.warn(self.warning, RuntimeWarning, stacklevel=3)
            log.warning(self.warning)
        self.enabled = False

    # -- live samples ------------------------------------------------------------------------
    def sample(self, device: str, sample: Any) -> None:
        """One decoded driver sample (any device; unknown devices are ignored)."""
        if not self.enabled:
            return
        with self._lock:
            self._sample(device, sample)

    def _sample(self, device: str, sample: Any) -> None:
        try:
            t = sample.t_s
            if device == ORBIT_DEVICE:
                orbit = self._orbit
                if t >= orbit.next_t:
                    orbit.next_t = t + orbit.min_dt
                    self._append(orbit, t, sample.x_m * 1e3)
                    self._orbit_y.append(sample.y_m * 1e3)
                    if len(self._orbit_y) > orbit.limit:
                        del self._orbit_y[: len(self._orbit_y) - orbit.limit]
            else:
                for entity, field, scale in SERIES.get(device, ()):
                    series = self._series.get(entity)
                    if series is None:
                        series = self._series[entity] = _Series(self._min_dt, self._max_buffered)
                    if t >= series.next_t:
                        series.next_t = t + series.min_dt
                        self._append(series, t, getattr(sample, field) * scale)
                if device == "lvdt":
                    self._rop(t, sample.position_m)
            self._last_t = t
            if time.monotonic() - self._last_send >= self._send_interval_s:
                self.send()
        except Exception as err:
            self._fail(err)

    def sample_callback(self, device: str) -> Any:
        """A callback for ``driver.subscribe(...)`` showing ``device``'s samples.

        A sample earlier than the next one any of the device's series takes (decimation to
        ``display_rate_hz``) is dropped at once, before :meth:`sample` (most of a 1 kHz
        device's samples); the LVDT's all go through (the ROP estimate takes every one)."""
        if device == "lvdt" or not self._min_dt:
            def show(sample: Any) -> None:
                self.sample(device, sample)

            return show
        entities = [entity for entity, _, _ in SERIES.get(device, ())]
        gate = [-math.inf]

        def show_decimated(sample: Any) -> None:
            t = sample.t_s
            if t < gate[0]:
                self._last_t = t
                return
            self.sample(device, sample)
            if device == ORBIT_DEVICE:
                gate[0] = self._orbit.next_t
            else:
                series = [self._series.get(e) for e in entities]
                gate[0] = min((s.next_t for s in series if s is not None), default=-math.inf)
                if None in series:
                    gate[0] = -math.inf

        return show_decimated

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
        tail_t, tail_xy = self._whirl_tail
        all_t = np.concatenate([tail_t, t])
        all_xy = np.concatenate([tail_xy, xy])
        sums = np.vstack([np.zeros((1, 2)), np.cumsum(all_xy, axis=0)])
        start = np.searchsorted(all_t, all_t - ORBIT_WINDOW_S, side="left")
        end = np.arange(1, len(all_t) + 1)
        mean = (sums[end] - sums[start]) / (end - start)[:, None]
        new = slice(len(tail_t), None)
        um = (all_xy[new] - mean[new]) * 1e3
        keep = all_t >= all_t[-1] - ORBIT_WINDOW_S
        self._whirl_tail = (all_t[keep], all_xy[keep])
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
            level = _EVENT_LEVELS.get(kind, "INFO")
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
            speed = _number(result.get("bottom_speed_mean_rpm"))
            tob = _number(result.get("tob_mean_Nm"))
            stack = result.get("stack_index", result.get("n_disks", 0))
            t = result.get("window_end_s")
            self._set_time(self._last_t if t is None else float(t))
            wob = _number(result.get("wob_mean_N", result.get("wob_nominal_N")))
            when = self._last_t if t is None else float(t)
            text = f"{self._shown_time(when):8.2f} s  result stack {stack}: {speed:.2f} rpm, TOB {tob:.2f} N m"
            if math.isfinite(wob):
                text += f", WOB {wob / 1e3:.2f} kN"
            self._rec.log(EVENTS_ENTITY, rr.TextLog(text, level="INFO"))
            if math.isfinite(speed) and math.isfinite(tob):
                curve = self._curves.setdefault(stack, StackCurve())
                curve.points.append((speed, tob))
                nominal = _number(result.get("wob_nominal_N"))
                curve.wob_N = nominal if math.isfinite(nominal) else wob
                n_disks = result.get("n_disks")
                curve.n_disks = n_disks if isinstance(n_disks, int) else None
                self._log_chart()
            self.send()
        except Exception as err:
            self._fail(err)

    def _log_chart(self) -> None:
        rr, rec = self._rr, self._rec
        chart = tob_chart(self._curves)
        root = CURVES_ORIGIN
        rec.log(f"{root}/grid", rr.LineStrips2D(chart.grid, colors=[(225, 225, 225)], radii=[0.15]))
        rec.log(f"{root}/axes", rr.LineStrips2D(chart.axes, colors=[(60, 60, 60)], radii=[0.25]))
        rec.log(
            f"{root}/ticks",
            rr.Points2D(
                chart.tick_positions,
                radii=[0.01],
                colors=[(60, 60, 60)],
                labels=chart.tick_labels,
                show_labels=True,
            ),
        )
        rec.log(
            f"{root}/titles",
            rr.Points2D(
                [p for p, _ in chart.titles],
                radii=[0.01],
                colors=[(60, 60, 60)],
                labels=[text for _, text in chart.titles],
                show_labels=True,
            ),
        )
        for i, (stack, line, anchor, text) in enumerate(chart.legend):
            colour = STACK_COLOURS[i % len(STACK_COLOURS)]
            entity = f"{root}/stack_{stack}"
            rec.log(entity, rr.LineStrips2D([chart.curves[stack]], colors=[colour], radii=[0.5]))
            rec.log(
                f"{entity}/points", rr.Points2D(chart.curves[stack], colors=[colour], radii=[1.2])
            )
            rec.log(f"{entity}/legend", rr.LineStrips2D([line], colors=[colour], radii=[0.6]))
            rec.log(
                f"{entity}/label",
                rr.Points2D(
                    [anchor], radii=[0.01], colors=[colour], labels=[text], show_labels=True
                ),
            )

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
            self._stop_server()

    def __enter__(self) -> "LiveView":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _rerun_executable() -> str:
    """The rerun binary of rerun-sdk (else the ``rerun`` command on PATH)."""
    import importlib.util

    spec = importlib.util.find_spec("rerun_cli")
    if spec is not None and spec.origin:
        binary = Path(spec.origin).with_name("rerun")
        if binary.exists():
            return str(binary)
    exe = shutil.which("rerun") or str(Path(sys.executable).with_name("rerun"))
    if not Path(exe).exists():
        raise RuntimeError("the rerun command (rerun-sdk) was not found")
    return exe


def _die_with_parent() -> None:
    """In the server's child process: SIGTERM when the thread that started it dies (even by
    SIGKILL), so a served viewer never outlives its command. Linux only."""
    import ctypes

    PR_SET_PDEATHSIG = 1
    ctypes.CDLL(None, use_errno=True).prctl(PR_SET_PDEATHSIG, signal.SIGTERM, 0, 0, 0)


def _port_open(port: int) -> bool:
    import socket

    with socket.socket() as sock:
        sock.settimeout(0.2)
        return sock.connect_ex(("127.0.0.1", port)) == 0


def _short(value: Any) -> str:
    if isinstance(value, float):
        return f"{value:.4g}"
    text = str(value)
    return text if len(text) <= 40 else text[:37] + "..."


def _number(value: Any) -> float:
    return float(value) if isinstance(value, (int, float)) and value is not None else math.nan


def event_text(kind: str, fields: Mapping[str, Any]) -> str:
    """The event log's row for a run event: its kind and its telling fields."""
    keys = _EVENT_FIELDS.get(kind)
    shown = {k: fields[k] for k in keys if k in fields} if keys else dict(fields)
    for key, good in _GOOD_FLAGS.items():  # flags only when they say something
        if shown.get(key) is good:
            del shown[key]
    if "wob_nominal_N" in shown:
        shown["WOB_kN"] = _number(shown.pop("wob_nominal_N")) / 1e3
    if "wob_static_mean_N" in shown:
        shown["WOB_kN"] = _number(shown.pop("wob_static_mean_N")) / 1e3
    details = " ".join(f"{k}={_short(v)}" for k, v in shown.items() if v is not None)
    return f"{kind} {details}".strip()


def orbit_clearance_mm(rig_raw: Mapping[str, Any] | None) -> float | None:
    """``borehole.clearance_m`` of a rig.yaml mapping, in mm (None if absent or not > 0)."""
    node = (rig_raw or {}).get("borehole")
    value = node.get("clearance_m") if isinstance(node, Mapping) else None
    if isinstance(value, (int, float)) and math.isfinite(value) and value > 0:
        return float(value) * 1e3
    return None


def default_clearance_mm() -> float | None:
    """The clearance of the project's config/rig.yaml (None if it cannot be read)."""
    try:
        from rig.config.rig import load_rig_config

        return orbit_clearance_mm(load_rig_config().raw)
    except Exception as err:  # the view never stops a run
        log.warning("live view: no borehole clearance from config/rig.yaml (%s)", err)
        return None
