"""What the live view shows, and where (rerun-sdk 0.41): entities, styles, the blueprint.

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

The recording stream, the buffering and the sinks are :mod:`rig.view.liveview`'s; this
module says what is drawn: the entities and their styles, the blueprint, the static rows, the
TOB chart's entities and the event log's rows.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Mapping
from typing import Any

import numpy as np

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
EVENT_LEVELS = {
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


def log_static(rr: Any, rec: Any, clearance_mm: float | None) -> None:
    """The static rows: series styles, step-marker styles, the clearance circle."""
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
    log_clearance(rr, rec, clearance_mm)


def log_clearance(rr: Any, rec: Any, clearance_mm: float | None) -> None:
    """The borehole clearance circle and the centre cross around the orbit (mm)."""
    c = clearance_mm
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


def log_tob_chart(rr: Any, rec: Any, curves: Mapping[Any, StackCurve],
                  logged: dict[str, Any] | None = None) -> None:
    """The TOB-vs-bottom-speed chart, whole (drawn again at each finished step).

    ``logged`` (kept by the caller from one call to the next): what each of the chart's
    entities was last logged with; an entity whose drawing is the same is not logged again
    (the viewer shows its last value: the same chart at every time, for a fraction of the
    calls: mostly only the growing stack's curve changes)."""
    chart = tob_chart(curves)
    root = CURVES_ORIGIN
    seen: dict[str, Any] = {} if logged is None else logged

    def log(entity: str, key: Any, archetype: Any, *args: Any, **kwargs: Any) -> None:
        if seen.get(entity) != key:
            rec.log(entity, archetype(*args, **kwargs))
            seen[entity] = key

    def arrays(items: Any) -> tuple[bytes, ...]:
        return tuple(np.ascontiguousarray(a, dtype=np.float64).tobytes() for a in items)

    grey = [(60, 60, 60)]
    log(f"{root}/grid", arrays(chart.grid), rr.LineStrips2D, chart.grid,
        colors=[(225, 225, 225)], radii=[0.15])
    log(f"{root}/axes", arrays(chart.axes), rr.LineStrips2D, chart.axes, colors=grey,
        radii=[0.25])
    log(f"{root}/ticks", (arrays([chart.tick_positions]), tuple(chart.tick_labels)),
        rr.Points2D, chart.tick_positions, radii=[0.01], colors=grey,
        labels=chart.tick_labels, show_labels=True)
    log(f"{root}/titles", tuple((tuple(p), text) for p, text in chart.titles), rr.Points2D,
        [p for p, _ in chart.titles], radii=[0.01], colors=grey,
        labels=[text for _, text in chart.titles], show_labels=True)
    for i, (stack, line, anchor, text) in enumerate(chart.legend):
        colour = STACK_COLOURS[i % len(STACK_COLOURS)]
        entity = f"{root}/stack_{stack}"
        curve = chart.curves[stack]
        drawn = (arrays([curve]), colour)
        log(entity, drawn, rr.LineStrips2D, [curve], colors=[colour], radii=[0.5])
        log(f"{entity}/points", drawn, rr.Points2D, curve, colors=[colour], radii=[1.2])
        log(f"{entity}/legend", (arrays([line]), colour), rr.LineStrips2D, [line],
            colors=[colour], radii=[0.6])
        log(f"{entity}/label", (tuple(anchor), text, colour), rr.Points2D, [anchor],
            radii=[0.01], colors=[colour], labels=[text], show_labels=True)


def _short(value: Any) -> str:
    if isinstance(value, float):
        return f"{value:.4g}"
    text = str(value)
    return text if len(text) <= 40 else text[:37] + "..."


def as_number(value: Any) -> float:
    """A number as a float; anything else (None, text) NaN."""
    return float(value) if isinstance(value, (int, float)) and value is not None else math.nan


def event_text(kind: str, fields: Mapping[str, Any]) -> str:
    """The event log's row for a run event: its kind and its telling fields."""
    keys = _EVENT_FIELDS.get(kind)
    shown = {k: fields[k] for k in keys if k in fields} if keys else dict(fields)
    for key, good in _GOOD_FLAGS.items():  # flags only when they say something
        if shown.get(key) is good:
            del shown[key]
    if "wob_nominal_N" in shown:
        shown["WOB_kN"] = as_number(shown.pop("wob_nominal_N")) / 1e3
    if "wob_static_mean_N" in shown:
        shown["WOB_kN"] = as_number(shown.pop("wob_static_mean_N")) / 1e3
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
