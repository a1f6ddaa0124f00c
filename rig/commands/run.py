"""``rig run tob``: the TOB-characteristic experiment (default: built-in simulated rig,
accelerated, default protocol), recorded to ``recordings/<session>/``.

    rig run tob [--protocol PATH] [--rig PATH] [--bus SPEC] [--out DIR] [--realtime]
                [--resume PATH] [--live/--no-live] [--rrd PATH] [--serve] [--fault SPEC]... [--json]

Exit codes: see ``EXIT_HELP`` (also in ``--help`` and the README).
"""

from __future__ import annotations

import argparse
import contextlib
import datetime as _dt
import json
import sys
import uuid
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

EXIT_HELP = """exit codes:
  0    finished: every step done, none tripped
  3    finished with tripped steps (each trip: quick stop, the motor at zero and every
       interlock clear for the hold-off, then the next step)
  4    aborted safely (interlock abort, too many trips in a stack, drive fault, device
       stale too long, WOB check failed, the recorder failed); the motor ends at zero
  1    failed: an unexpected error (the motor is still brought to zero)
  2    invalid protocol, rig config or options: nothing was opened, nothing moved
  130  interrupted by Ctrl-C (SIGINT); 143 by SIGTERM, 129 by SIGHUP: the motor ends at
       zero, the recording and the results are written, --resume continues"""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.formatter_class = argparse.RawDescriptionHelpFormatter
    parser.epilog = EXIT_HELP
    parser.add_argument("plan", choices=["tob", "spinup"],
                        help="the experiment plan (tob: the TOB characteristic; spinup: the "
                        "spin-up check, config/protocols/spinup.yaml)")
    parser.add_argument("--protocol", metavar="PATH",
                        help="protocol file (default config/protocols/tob.yaml, or "
                        "spinup.yaml)")
    parser.add_argument("--rig", metavar="PATH", help="rig config (default config/rig.yaml)")
    parser.add_argument("--bus", metavar="SPEC", default=None,
                        help="bus spec: sim (built-in simulated rig, default), socketcan:can0, "
                        "socketcan:vcan0, virtual:NAME, INTERFACE:CHANNEL")
    parser.add_argument("--out", metavar="DIR", default="recordings",
                        help="parent folder of the session's recording folder "
                        "(default recordings)")
    parser.add_argument("--realtime", action="store_true",
                        help="built-in simulated rig in real time (wall clock) instead of "
                        "accelerated")
    parser.add_argument("--resume", metavar="PATH",
                        help="continue an interrupted session (its folder, checkpoint.json or "
                        ".mcap)")
    parser.add_argument("--live", dest="live", action="store_true", default=None,
                        help="live view (rerun): the viewer where there is a display, else --rrd")
    parser.add_argument("--no-live", dest="live", action="store_false", help="no live view")
    parser.add_argument("--rrd", metavar="PATH",
                        help="write the live view to this .rrd file (default with no display: "
                        "<recording folder>/<session>.rrd)")
    parser.add_argument("--serve", action="store_true",
                        help="live view as a web viewer on 127.0.0.1 (--grpc-port, --web-port), "
                        "up until Ctrl-C after the run")
    parser.add_argument("--grpc-port", type=int, default=9876, help="--serve: gRPC port")
    parser.add_argument("--web-port", type=int, default=9090, help="--serve: web viewer port")
    parser.add_argument("--force", action="store_true", help="replace an existing --rrd file")
    parser.add_argument("--fault", metavar="SPEC", action="append", default=[],
                        help="simulated rig fault NAME@T (repeatable), e.g. torque_spike@30")
    parser.add_argument("--operator", choices=["auto", "terminal", "unattended"], default=None,
                        help="who changes the disk stacks: auto (the built-in simulated rig, its "
                        "default), terminal (prompts; the default on any other bus), unattended "
                        "(nobody: only logged, the WOB check decides)")
    parser.add_argument("--plant", metavar="PATH",
                        help="plant config of the built-in simulated rig (default config/sim.yaml)")
    parser.add_argument("--seed", type=int, default=0, help="simulated rig seed (default 0)")
    parser.add_argument("--json", action="store_true", help="print a JSON summary")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")


def new_session_id() -> str:
    now = _dt.datetime.now(_dt.timezone.utc)
    return f"tob-{now:%Y%m%dT%H%M%SZ}-{uuid.uuid4().hex[:6]}"


def run(args: argparse.Namespace) -> int:
    from rig.signals import stop_signals

    if args.plan == "spinup":
        return _run_spinup(args)
    options = TobRunOptions(
        protocol=args.protocol,
        rig=args.rig,
        bus=args.bus,
        out=args.out,
        realtime=args.realtime,
        resume=args.resume,
        live=args.live,
        rrd=args.rrd,
        force=args.force,
        faults=list(args.fault),
        seed=args.seed,
        plant=args.plant,
        operator=args.operator,
        quiet=args.quiet or args.json,
    )
    with stop_signals():
        if args.serve:
            from rig.view.serve import served_view

            with served_view("rig run tob", args.grpc_port, args.web_port,
                             done="run done") as view:
                options.view = view
                outcome = run_tob(options)
                _report(args, outcome)
        else:
            outcome = run_tob(options)
            _report(args, outcome)
    return outcome.exit_code


def _report(args: argparse.Namespace, outcome: Any) -> None:
    if args.json:
        print(json.dumps(outcome.summary_json(), indent=1))
    elif not args.quiet:
        _print_summary(outcome.summary_json())
    if outcome.status not in ("finished",) and (args.quiet or args.json):
        sys.stderr.write(f"rig run tob: {outcome.status}: {outcome.reason}\n")


def _run_spinup(args: argparse.Namespace) -> int:
    from rig.commands.run_spinup import SpinupOptions, run_spinup
    from rig.config.paths import CONFIG_DIR
    from rig.signals import stop_signals

    with stop_signals():
        outcome = run_spinup(SpinupOptions(
            protocol=args.protocol or str(CONFIG_DIR / "protocols" / "spinup.yaml"),
            rig=args.rig, bus=args.bus, out=args.out, realtime=args.realtime,
            faults=list(args.fault), seed=args.seed))
    doc = outcome.summary_json()
    if args.json:
        print(json.dumps(doc, indent=1))
    if not args.json or outcome.status != "finished":
        sys.stderr.write(f"rig run spinup: {outcome.status} ({outcome.reason}); "
                         f"recording {outcome.recording}\n")
    return outcome.exit_code


def _print_summary(doc: dict[str, Any]) -> None:
    sys.stderr.write(
        f"rig run tob: {doc['status']} ({doc['reason']}): {doc['steps']} steps, "
        f"{doc['settled']} settled, {doc['tripped']} tripped; "
        f"{doc['duration_sim_s']:.0f} s simulated in {doc['wall_s']:.1f} s wall\n"
        f"  recording {doc['recording']}\n  results   {doc['results_csv']}\n"
        f"  plot      {doc['plot']}\n"
        + (f"  live view {doc['rrd']}  (open with: rerun {doc['rrd']})\n" if doc.get("rrd") else "")
    )


# ----------------------------------------------------------------------------- the run


@dataclass
class TobRunOptions:
    """Everything ``rig run tob`` takes (also for calling it from Python and tests)."""

    protocol: str | None = None
    rig: str | None = None
    bus: str | None = None
    out: str = "recordings"
    realtime: bool = False
    resume: str | None = None
    live: bool | None = None  # None: on, as the viewer with a display, else an .rrd file
    rrd: str | None = None
    force: bool = False  # replace an existing --rrd file (rig.output)
    faults: list[str] = field(default_factory=list)
    seed: int = 0
    plant: str | None = None  # plant config of the built-in simulated rig (config/sim.yaml)
    operator: str | None = None  # auto | terminal | unattended (None: auto with the sim)
    quiet: bool = True
    keyboard: bool = True  # pause/resume keys when stdin is a TTY
    #: an object like rig.run.operator.KeyboardControl (pause_requested, stop_requested events)
    #: to use instead of the terminal's keys (tests, other front ends)
    controls: Any = None
    #: a live view opened (and closed) by the caller, e.g. rig run tob --serve: used, not closed
    view: Any = None
    #: test hook: called with the runner's RigHandle and session before the plan starts
    before_run: Callable[[Any, Any], None] | None = None
    #: in an accelerated session the recorder encodes and writes in a process of its own
    #: (rig.recording.writer_process, off this process's GIL; a real-time session always
    #: records in a thread: record_session); False: in a thread here, which starts about 1 s
    #: sooner (many short runs, as the engine's property test)
    writer_process: bool = True


@dataclass
class TobRunOutcome:
    session: str
    status: str
    reason: str
    recording_dir: Path
    recording: Path
    results_csv: Path
    results_json: Path
    plot: Path
    rrd: Path | None
    summary: Any  # rig.run.tob.RunSummary

    @property
    def exit_code(self) -> int:
        """See ``EXIT_HELP``."""
        return int(getattr(self.summary, "exit_code", 1))

    def summary_json(self) -> dict[str, Any]:
        s = self.summary
        return {
            "session": self.session,
            "recording": str(self.recording),
            "results_csv": str(self.results_csv),
            "results_json": str(self.results_json),
            "plot": str(self.plot),
            "steps": s.steps,
            "settled": s.settled,
            "tripped": s.tripped,
            "duration_sim_s": round(s.duration_sim_s, 6),
            "wall_s": round(s.wall_s, 3),
            "status": self.status,
            "reason": self.reason,
            "exit_code": self.exit_code,
            "trips": len(s.trips),
            "rrd": str(self.rrd) if self.rrd else None,
        }


@dataclass
class _ResumeState:
    session: str
    protocol_raw: dict[str, Any]
    protocol_path: str
    results: list[Any]
    previous_recording: str
    status: str


def load_resume_state(path: str | Path) -> _ResumeState:
    """The checkpoint of an interrupted session (its folder, checkpoint.json or its .mcap)."""
    from rig.errors import ConfigError
    from rig.run.results import StepResult

    p = Path(path)
    candidates = [p] if p.is_file() and p.suffix == ".json" else []
    folder = p if p.is_dir() else p.parent
    candidates.append(folder / CHECKPOINT_NAME)
    for c in candidates:
        if c.is_file():
            try:
                doc = json.loads(c.read_text(encoding="utf-8"))
                return _ResumeState(
                    session=str(doc["session"]),
                    protocol_raw=dict(doc["protocol"]),
                    protocol_path=str(doc.get("protocol_path", c)),
                    results=[StepResult.from_dict(r) for r in doc.get("results", [])],
                    previous_recording=str(doc.get("recording", "")),
                    status=str(doc.get("status", "")),
                )
            except (ValueError, KeyError, TypeError) as err:
                raise ConfigError(c, "<checkpoint>", "a checkpoint written by rig run tob",
                                  repr(err)) from err
    raise ConfigError(path, "--resume", f"a session folder with {CHECKPOINT_NAME}",
                      "no checkpoint there")


CHECKPOINT_NAME = "checkpoint.json"


def _resume_folder(out: Path, session: str) -> Path:
    k = 1
    while (out / f"{session}-resume{k}").exists():
        k += 1
    return out / f"{session}-resume{k}"


def run_tob(options: TobRunOptions) -> TobRunOutcome:
    """Validate, open the rig, record, run the TOB plan, write the results. Motor ends at 0."""
    import yaml

    from rig.config.plan import (
        DEFAULT_PROTOCOL,
        load_tob_plan_config,
        parse_tob_plan_config,
        rig_context,
    )
    from rig.config.rig import load_rig_config
    from rig.errors import ConfigError
    from rig.output import atomic_output
    from rig.plans.tob import iter_steps, tob_plan
    from rig.run.engine import Sinks
    from rig.run.operator import KeyboardControl
    from rig.run.results import write_results_csv, write_results_json
    from rig.run.tob import REQUIRED_DEVICES, TobRunner
    from rig.run.validate import validate_tob_run
    from rig.signals import shielded

    # 1. everything is validated before any bus is opened (the motor cannot move before)
    rig_config = load_rig_config(options.rig)
    wob, limits = rig_context(rig_config.raw)
    if options.resume and options.protocol:
        raise ConfigError("rig run tob", "--protocol", "no protocol with --resume (the "
                          "interrupted session's own protocol is used)", options.protocol)
    resume = load_resume_state(options.resume) if options.resume else None
    if resume is not None and resume.status == "finished":
        raise ConfigError(options.resume, "--resume", "an interrupted or aborted session",
                          "a session that finished (nothing left to run)")
    if resume is not None:
        cfg = parse_tob_plan_config(resume.protocol_raw, resume.protocol_path, wob=wob,
                                    limits=limits)
        protocol_bytes = yaml.safe_dump(resume.protocol_raw, sort_keys=False).encode()
        session_id = resume.session
        previous = resume.results
    else:
        protocol_path = Path(options.protocol) if options.protocol else DEFAULT_PROTOCOL
        cfg = load_tob_plan_config(protocol_path, wob=wob, limits=limits)
        protocol_bytes = protocol_path.read_bytes()
        session_id = new_session_id()
        previous = []
    done = {r.step_id for r in previous}
    validate_tob_run(cfg, rig_config, rig_config.load_dbc(), REQUIRED_DEVICES)
    remaining = [s for s in iter_steps(cfg) if s.step_id not in done]
    bus_spec = options.bus or rig_config.bus_spec
    _check_options(options, bus_spec)

    out = Path(options.out)
    rec_dir = _resume_folder(out, session_id) if resume else out / session_id
    rec_dir.mkdir(parents=True, exist_ok=False)
    recording = rec_dir / f"{rec_dir.name}.mcap"
    results_csv = rec_dir / "results.csv"
    results_json = rec_dir / "results.json"
    plot = rec_dir / "tob_vs_speed.png"

    summary = None
    rrd_path: Path | None = None
    stack = contextlib.ExitStack()
    try:
        session = stack.enter_context(_open_session(bus_spec, rig_config, options))
        recorder = _open_recorder(
            recording, rig_config, cfg, protocol_bytes, session_id, bus_spec, options,
            resume.previous_recording if resume else None, session,
        )
        stack.callback(recorder.close)
        live, rrd_path = _open_liveview(options, rec_dir, session_id, session)
        if live is not None and hasattr(live, "show_session"):
            from rig.recording.metadata import session_properties

            live.show_session(session_properties(recorder.metadata))
        if live is not None:
            if live is not options.view:  # the caller's view is the caller's to close
                stack.callback(live.close)
        # the recorder is required (its failure stops the run safely), the live view optional
        sinks = Sinks(required=[recorder], optional=[live] if live is not None else [])
        keyboard = options.controls
        if keyboard is None and options.keyboard:
            keyboard = KeyboardControl().start()
            stack.callback(keyboard.close)
            if not keyboard.active:
                keyboard = None
        operator = _operator(options.operator, session, cfg, keyboard)
        progress = None
        if not options.quiet:
            from rig.commands.run_progress import RichProgress

            progress = RichProgress(cfg, remaining, previous)
            stack.callback(progress.close)
        handle = _rig_handle(session)
        runner = TobRunner(
            cfg, handle, operator, session=session_id, sinks=sinks, progress=progress,
            keyboard=keyboard, checkpoint_path=rec_dir / CHECKPOINT_NAME,
            previous_results=previous, recording=str(recording),
        )
        if options.before_run is not None:
            options.before_run(handle, session)
        try:
            summary = runner.run(tob_plan(cfg, done=done))
        except KeyboardInterrupt:
            summary = runner.summary
        except BaseException:
            summary = getattr(runner, "summary", None)  # results so far are still written
            raise
    finally:
        with shielded():  # a stop signal now waits until the files are finished
            # the plot is drawn meanwhile, on its own thread (the recorder's close waits for
            # its writer process to finish the file); waited for before returning
            results = summary.results if summary is not None else None
            plotted = None if results is None else _in_background(
                lambda: _write_plot(plot, results, session_id))
            try:
                stack.close()  # progress, keyboard, live view, recorder (the file), session
                if summary is not None:
                    with atomic_output(results_csv) as tmp:
                        write_results_csv(tmp, summary.results)
                    with atomic_output(results_json) as tmp:
                        write_results_json(tmp, summary.results, {
                            "session": session_id, "status": summary.status,
                            "reason": summary.reason, "protocol": cfg.path,
                            "recording": str(recording),
                            "wob_checks": [_plain(w) for w in summary.wob_checks],
                            "duration_sim_s": summary.duration_sim_s,
                            "wall_s": summary.wall_s,
                        })
            except BaseException:
                if plotted is not None:
                    plotted(raise_error=False)  # the first error is the one raised
                raise
            if plotted is not None:
                plotted()
    assert summary is not None
    return TobRunOutcome(session_id, summary.status, summary.reason, rec_dir, recording,
                         results_csv, results_json, plot, rrd_path, summary)


def _write_plot(plot: Path, results: Any, session_id: str) -> None:
    from rig.output import atomic_output
    from rig.run.results import plot_tob_curves

    with atomic_output(plot) as tmp:
        plot_tob_curves(tmp, results, title=f"TOB characteristic, session {session_id}")


def _in_background(work: Callable[[], None]) -> Callable[..., None]:
    """Run ``work`` on a thread now; the returned ``wait(raise_error=True)`` joins it and
    raises what ``work`` raised."""
    import threading

    failed: list[BaseException] = []

    def target() -> None:
        try:
            work()
        except BaseException as err:
            failed.append(err)

    thread = threading.Thread(target=target, name="tob plot", daemon=True)
    thread.start()

    def wait(raise_error: bool = True) -> None:
        thread.join()
        if failed and raise_error:
            raise failed[0]

    return wait


def _check_options(options: TobRunOptions, bus_spec: str) -> None:
    """Options that cannot work together, found before anything is opened."""
    from rig.errors import ConfigError

    if options.faults:
        if bus_spec != "sim":
            raise ConfigError("rig run tob", "--fault", "the built-in simulated rig (--bus sim)",
                              bus_spec)
        from sim.rig import parse_fault_spec

        for spec in options.faults:
            parse_fault_spec(spec)  # a bad spec: sim.errors.ConfigError naming it
    if options.plant is not None:
        if bus_spec != "sim":
            raise ConfigError("rig run tob", "--plant", "the built-in simulated rig (--bus sim)",
                              bus_spec)
        from rig.config.sim import load_plant_config

        load_plant_config(options.plant)  # a bad file: ConfigError naming the line and key
    if options.operator == "auto" and bus_spec != "sim":
        raise ConfigError("rig run tob", "--operator auto",
                          "the built-in simulated rig (--bus sim)", bus_spec)
    if options.rrd:
        from rig.commands.flags import rrd_path

        rrd_path(options.rrd, force=options.force)


def _operator(kind: str | None, session: Any, cfg: Any, keyboard: Any) -> Any:
    from rig.errors import ConfigError
    from rig.run.operator import AutomaticOperator, TerminalOperator, UnattendedOperator

    sim = getattr(session, "sim", None)
    kind = kind or ("auto" if sim is not None else "terminal")
    if kind == "auto":
        if sim is None:
            raise ConfigError("rig run tob", "--operator auto",
                              "the built-in simulated rig (--bus sim)",
                              getattr(session, "spec", "another bus"))
        return AutomaticOperator(sim, on_wob_fail=cfg.wob_check.on_fail)
    if kind == "unattended":
        return UnattendedOperator(on_wob_fail=cfg.wob_check.on_fail, out=sys.stderr)
    return TerminalOperator(keyboard, keep_alive=lambda: session.sleep(0.05))


def _plain(obj: Any) -> Any:
    from dataclasses import asdict

    from rig.values import json_safe

    return json_safe(asdict(obj))


def _open_session(bus_spec: str, rig_config: Any, options: TobRunOptions) -> Any:
    from rig.session.core import Session

    return Session(bus_spec, config=rig_config, seed=options.seed, faults=options.faults,
                   plant_config=_plant_config(options),
                   realtime=bus_spec == "sim" and options.realtime)


def _plant_config(options: TobRunOptions) -> dict[str, Any] | None:
    if options.plant is None:
        return None
    from rig.config.sim import load_plant_config

    return load_plant_config(options.plant)


def _open_recorder(
    path: Path, rig_config: Any, cfg: Any, protocol_bytes: bytes, session_id: str,
    bus_spec: str, options: TobRunOptions, resumed_from: str | None, session: Any,
) -> Any:
    from rig.recording.writer import record_session

    return record_session(
        session, path,
        protocol={"plan": "tob", "path": cfg.path, "description": cfg.description,
                  "protocol": dict(cfg.raw)},
        session_fields={"session_id": session_id, "resumed_from": resumed_from or "",
                        "faults": options.faults, "seed": options.seed},
        attachments={"protocol.yaml": protocol_bytes},
        process=options.writer_process,
    )


def _open_liveview(options: TobRunOptions, rec_dir: Path, session_id: str,
                   session: Any) -> tuple[Any, Path | None]:
    """The rerun live view, or (None, None). A failure here only warns."""
    import logging

    if options.view is not None:
        for device, driver in session.drivers.drivers.items():
            options.view.watch(driver, device)
        return options.view, None
    if options.live is False:
        return None, None
    rrd = Path(options.rrd) if options.rrd else None
    from rig.view.serve import has_display

    if rrd is None and not has_display():
        rrd = rec_dir / f"{rec_dir.name}.rrd"
    try:
        from rig.view.liveview import LiveView  # owned by the recorder/live-view work

        view = LiveView(session_id, sink="rrd" if rrd is not None else "auto", rrd_path=rrd)
        if not view.enabled:
            logging.getLogger("rig.run").warning("live view off: %s", view.warning)
            view.close()
            return None, None
        for device, driver in session.drivers.drivers.items():
            view.watch(driver, device)
    except Exception as err:
        logging.getLogger("rig.run").warning("live view failed to start: %s", err)
        return None, None
    return view, rrd


def _rig_handle(session: Any) -> Any:
    from rig.run.engine import DriverMotorControl
    from rig.run.tob_data import RigHandle

    drivers = session.drivers
    return RigHandle(
        clock=session.clock,
        motor=DriverMotorControl(drivers.motor, session.db),
        drivers=dict(drivers.drivers),
        simulated_rig=getattr(session, "sim", None),
        accelerated=getattr(session, "mode", "") == "accelerated",
    )
