"""Live view of a session in the rerun viewer (rerun-sdk 0.41).

One rerun recording stream per session, with a blueprint laid out for the TOB experiment:
top and bottom speed, TOB and WOB, spindle position and ROP, the eddy-probe orbit (x-y, the
last 2 s), the TOB-vs-bottom-speed curves (one per disk stack, growing as steps finish) and
the event log. Entities (timeline ``time``, seconds of device sample time):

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
``orbit/bha``              eddy_probes ``x_m``, ``y_m``           mm
``tob_vs_speed/stack_<i>`` step results (bottom speed, -TOB)      rpm, N m
``events``                 run events and step results            text
=========================  =====================================  ======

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
import time
import uuid
import warnings
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from rig.values import ROP_INTERVAL_S, ROP_WINDOW_S, TrailingRop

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

#: display name, colour of each series
_STYLE: dict[str, tuple[str, tuple[int, int, int]]] = {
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
_STACK_COLOURS = [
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


def blueprint() -> Any:
    """The experiment's layout."""
    import rerun as rr
    import rerun.blueprint as rrb

    orbit_range = rrb.VisibleTimeRanges(
        timeline=TIMELINE,
        start=rr.TimeRangeBoundary.cursor_relative(seconds=-2.0),
        end=rr.TimeRangeBoundary.cursor_relative(),
    )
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
                    name="BHA orbit x-y (mm), last 2 s", origin="/orbit", time_ranges=orbit_range
                ),
            ),
            rrb.Horizontal(
                rrb.Spatial2DView(
                    name="TOB (N m, up) vs bottom speed (rpm)", origin=f"/{CURVES_ORIGIN}"
                ),
                rrb.TextLogView(name="Events", origin=f"/{EVENTS_ENTITY}"),
            ),
        ),
        rrb.TimePanel(state="collapsed"),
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
        self._curves: dict[Any, list[tuple[float, float]]] = {}
        self._last_send = time.monotonic()
        self._last_t = 0.0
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
        bp = blueprint()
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
        for entity, (label, colour) in _STYLE.items():
            rec.log(entity, rr.SeriesLines(names=label, colors=[colour], widths=1.5), static=True)
        rec.log(EVENTS_ENTITY, rr.TextLog(f"session {self.name}", level="INFO"), static=True)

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
        """A callback for ``driver.subscribe(...)`` showing ``device``'s samples."""

        def show(sample: Any) -> None:
            self.sample(device, sample)

        return show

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
            rr.send_columns(
                entity,
                indexes=[rr.TimeColumn(TIMELINE, duration=np.asarray(times_s, dtype=np.float64))],
                columns=rr.Scalars.columns(scalars=np.asarray(values, dtype=np.float64)),
                recording=self._rec,
            )
        except Exception as err:
            self._fail(err)

    def orbit(
        self,
        times_s: Sequence[float] | np.ndarray,
        x_mm: Sequence[float] | np.ndarray,
        y_mm: Sequence[float] | np.ndarray,
    ) -> None:
        """BHA lateral positions (mm), one point per time."""
        if not self.enabled or len(times_s) == 0:
            return
        rr = self._rr
        try:
            xy = np.column_stack(
                [np.asarray(x_mm, dtype=np.float32), np.asarray(y_mm, dtype=np.float32)]
            )
            rr.send_columns(
                ORBIT_ENTITY,
                indexes=[rr.TimeColumn(TIMELINE, duration=np.asarray(times_s, dtype=np.float64))],
                columns=rr.Points2D.columns(
                    positions=xy, radii=np.full(len(xy), 0.01, dtype=np.float32)
                ),
                recording=self._rec,
            )
        except Exception as err:
            self._fail(err)

    # -- run events and step results --------------------------------------------------------
    def event(self, kind: str, t_s: float | None = None, **fields: Any) -> None:
        """One run event, in the event log."""
        if not self.enabled:
            return
        try:
            rr = self._rr
            level = "WARN" if kind in ("interlock_tripped", "paused") else "INFO"
            details = " ".join(f"{k}={_short(v)}" for k, v in fields.items())
            self._rec.set_time(TIMELINE, duration=self._last_t if t_s is None else float(t_s))
            self._rec.log(EVENTS_ENTITY, rr.TextLog(f"{kind} {details}".strip(), level=level))
            if kind in ("step_done", "run_ended", "interlock_tripped"):
                self.send()
        except Exception as err:
            self._fail(err)

    def step_result(self, result: Mapping[str, Any]) -> None:
        """One finished step: extends its stack's TOB-vs-bottom-speed curve."""
        if not self.enabled:
            return
        try:
            rr = self._rr
            speed = float(result.get("bottom_speed_mean_rpm", math.nan))
            tob = float(result.get("tob_mean_Nm", math.nan))
            stack = result.get("stack_index", result.get("n_disks", 0))
            t = result.get("window_end_s")
            self._rec.set_time(TIMELINE, duration=self._last_t if t is None else float(t))
            wob = result.get("wob_mean_N", result.get("wob_nominal_N"))
            text = f"step stack={stack} speed={speed:.2f} rpm TOB={tob:.2f} N m"
            if isinstance(wob, (int, float)):
                text += f" WOB={wob / 1e3:.2f} kN"
            self._rec.log(EVENTS_ENTITY, rr.TextLog(text, level="INFO"))
            if math.isfinite(speed) and math.isfinite(tob):
                points = self._curves.setdefault(stack, [])
                points.append((speed, -tob))  # rerun's 2D y axis points down
                points.sort()
                self._log_curve(stack, points, wob)
            self.send()
        except Exception as err:
            self._fail(err)

    def _log_curve(self, stack: Any, points: list[tuple[float, float]], wob: Any) -> None:
        rr = self._rr
        index = list(self._curves).index(stack)
        colour = _STACK_COLOURS[index % len(_STACK_COLOURS)]
        entity = f"{CURVES_ORIGIN}/stack_{stack}"
        label = f"stack {stack}" + (
            f" ({wob / 1e3:.2f} kN)" if isinstance(wob, (int, float)) else ""
        )
        self._rec.log(
            entity, rr.LineStrips2D([points], colors=[colour], labels=[label], radii=[0.05])
        )
        self._rec.log(
            f"{entity}/points",
            rr.Points2D(
                points, colors=[colour], radii=[0.3], labels=[f"{-y:.1f}" for _, y in points]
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
