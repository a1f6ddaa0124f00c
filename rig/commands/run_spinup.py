"""``rig run spinup``: the spin-up check (``rig.plans.spinup``) on the run engine, recorded to
``<out>/<session>/<session>.mcap``. Same bus, rig, fault and exit-code conventions as
``rig run tob``."""

from __future__ import annotations

import contextlib
import datetime as _dt
import uuid
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any


@dataclass
class SpinupOutcome:
    session: str
    status: str
    reason: str
    recording: Path
    points: list[Any]
    exit_code: int
    duration_sim_s: float

    def summary_json(self) -> dict[str, Any]:
        return {"session": self.session, "status": self.status, "reason": self.reason,
                "exit_code": self.exit_code, "recording": str(self.recording),
                "duration_sim_s": round(self.duration_sim_s, 6),
                "points": [p.__dict__ for p in self.points]}


@dataclass
class SpinupOptions:
    protocol: str
    rig: str | None = None
    bus: str | None = None
    out: str = "recordings"
    realtime: bool = False
    faults: list[str] = field(default_factory=list)
    seed: int = 0
    before_run: Any = None  # test hook: called with the session before the plan starts


def run_spinup(options: SpinupOptions) -> SpinupOutcome:
    """Validate (before any bus opens), open the rig, record, run the check. Motor ends at 0."""
    from rig.config.plan import rig_context
    from rig.config.rig import load_rig_config
    from rig.plans.spinup import load_spinup_config, spinup_plan
    from rig.recording.writer import record_session
    from rig.run.engine import DriverMotorControl, RunEngine, Sinks, TripPolicy
    from rig.run.operator import AutomaticOperator, UnattendedOperator
    from rig.run.suspenders import build_suspenders
    from rig.run.validate import check_dbc_ranges, check_devices, check_ramp
    from rig.session.core import Session

    rig_config = load_rig_config(options.rig)
    _, limits = rig_context(rig_config.raw)
    cfg = load_spinup_config(options.protocol, limits)
    devices = ("motor",)
    check_ramp(cfg.path, max(cfg.speeds_rpm), cfg.ramp_rpm_per_s, cfg.stop_timeout_s)
    check_dbc_ranges(rig_config, rig_config.load_dbc(), max(cfg.speeds_rpm), cfg.path)
    check_devices(rig_config, devices)
    bus = options.bus or rig_config.bus_spec
    session_id = f"spinup-{_dt.datetime.now(_dt.timezone.utc):%Y%m%dT%H%M%SZ}-" \
                 f"{uuid.uuid4().hex[:6]}"
    rec_dir = Path(options.out) / session_id
    rec_dir.mkdir(parents=True, exist_ok=False)
    recording = rec_dir / f"{session_id}.mcap"
    points: list[Any] = []
    with contextlib.ExitStack() as stack:
        session = stack.enter_context(Session(
            bus, config=rig_config, seed=options.seed, faults=options.faults,
            realtime=bus == "sim" and options.realtime))
        recorder = record_session(session, recording, protocol={"plan": "spinup",
                                                                 "path": cfg.path})
        stack.callback(recorder.close)
        motor = DriverMotorControl(session.drivers.motor, session.db)
        drivers = dict(session.drivers.drivers)
        operator = AutomaticOperator(session.sim) if session.sim is not None \
            else UnattendedOperator()
        engine = RunEngine(
            session.clock, motor, drivers=drivers,
            suspenders=build_suspenders(None, limits, devices=devices,
                                        stale_timeout_s=cfg.stale_timeout_s,
                                        fault_code=motor.fault_code, file=cfg.path),
            policy=TripPolicy(hold_off_s=cfg.hold_off_s, max_trips=cfg.max_trips,
                              on_trip=cfg.on_trip, stop_timeout_s=cfg.stop_timeout_s,
                              resume_timeout_s=cfg.stale_timeout_s),
            operator=operator, sinks=Sinks(required=[recorder]),
            speed_range_rpm=(limits.speed_min_rpm, limits.speed_max_rpm),
            acceleration_rpm_per_s=limits.acceleration_rpm_per_s,
            required_devices=devices, accelerated=session.mode == "accelerated",
        )
        if options.before_run is not None:
            options.before_run(session)

        outcome = engine.run(spinup_plan(cfg, points), started={"session": session_id, "plan": "spinup",
                                              "protocol": cfg.path})
    return SpinupOutcome(session_id, outcome.status, outcome.reason, recording, points,
                         outcome.exit_code, outcome.t1_s - outcome.t0_s)
