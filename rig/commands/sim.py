"""``rig sim``: the simulated rig as a node on a bus.

    rig sim --bus socketcan:vcan0 --realtime            # for other processes (rig run tob --bus ...)
    rig sim --bus virtual:demo --duration 10 --fault torque_spike@5
    rig sim --bus socketcan:vcan0 --realtime --time-scale 0.15 --control stdin   # slow machine

Accelerated mode (the default) sends every frame as fast as it can, stamped with simulated
time; ``--realtime`` paces the frames to the wall clock and prints the p99 lateness of frames
against their schedule at the end; ``--time-scale S`` paces them at S simulated seconds per
wall second. ``--control stdin`` takes operator commands, one a line, each acknowledged on
stdout: ``stack N`` (N disks on the BHA), ``fault SPEC`` (``NAME@+T...`` is T s from now),
``pause``, ``resume``, ``status``, ``quit`` (the end of stdin quits too). Ctrl-C (or SIGTERM)
stops cleanly (the summary is still printed).
"""

from __future__ import annotations

import argparse
import json
import math
import queue
import signal
import sys
import threading
import time
from collections.abc import Callable, Iterable, Sequence
from typing import Any, TextIO

from rig.errors import ConfigError, RigError
from sim.errors import SimError

CHUNK_S = 0.005  # accelerated mode advances the plant in 5 ms chunks
CONTROL_COMMANDS = "stack N, fault SPEC, pause, resume, status, quit"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--bus", required=True, metavar="SPEC",
                        help="bus to join: virtual:NAME, socketcan:vcan0, INTERFACE:CHANNEL")
    parser.add_argument("--realtime", action="store_true",
                        help="pace frames to the wall clock (default: accelerated, sim owns time)")
    parser.add_argument("--time-scale", type=float, default=None, metavar="S",
                        help="with --realtime: simulated seconds per wall second (default 1; "
                        "below 1 for machines that cannot keep up, e.g. 0.15 in the QEMU guest)")
    parser.add_argument("--max-lag", type=float, default=None, metavar="S",
                        help="with --realtime: wall seconds behind schedule after which the "
                        "schedule slips instead of sending the backlog in a burst (default: never)")
    parser.add_argument("--control", choices=["stdin"], default=None,
                        help="take operator commands on stdin, one a line, acknowledged on "
                        f"stdout: {CONTROL_COMMANDS}; the end of stdin stops it")
    parser.add_argument("--duration", type=float, default=None, metavar="S",
                        help="simulated seconds to run (default: until Ctrl-C)")
    parser.add_argument("--fault", action="append", default=[], metavar="SPEC",
                        help="inject a fault: NAME@T[:DURATION][:DEVICE] (repeatable); names: "
                        "dropped_frames, stuck_sensor, noise_burst, torque_spike, silent_node, "
                        "late_frames, bus_off")
    parser.add_argument("--faults", default=None, metavar="PATH",
                        help="YAML file with a faults: list (as in config/sim.yaml)")
    parser.add_argument("--seed", type=int, default=0, help="noise seed (deterministic per seed)")
    parser.add_argument("--stack", type=int, default=None, metavar="N",
                        help="WOB disks on the BHA at start (default: initial_stack of sim.yaml)")
    parser.add_argument("--rig", default=None, metavar="PATH", help="rig config (config/rig.yaml)")
    parser.add_argument("--plant", default=None, metavar="PATH", help="plant config (config/sim.yaml)")
    parser.add_argument("--json", action="store_true", help="print the summary as JSON")


def _open(bus_spec: str, realtime: bool) -> Any:
    from rig.errors import BusError
    from rig.session.bus import open_bus, parse_bus_spec

    if bus_spec.strip() == "sim":
        raise BusError("rig sim --bus 'sim': give a bus other nodes can join, "
                       "e.g. virtual:NAME or socketcan:vcan0")
    kwargs: dict[str, Any] = {}
    if parse_bus_spec(bus_spec).interface == "virtual" and not realtime:
        kwargs["preserve_timestamps"] = True  # accelerated: frames keep their simulated time
    return open_bus(bus_spec, **kwargs)


def run_sim(
    bus_spec: str,
    *,
    duration_s: float | None = None,
    realtime: bool = False,
    faults: Sequence[str] = (),
    faults_path: str | None = None,
    seed: int = 0,
    stack: int | None = None,
    rig_path: str | None = None,
    plant_path: str | None = None,
    stop_event: threading.Event | None = None,
    on_started: Callable[[Any], None] | None = None,
    time_scale: float | None = None,
    max_lag_s: float | None = None,
    control: Iterable[str] | None = None,
    reply: TextIO | None = None,
) -> dict[str, Any]:
    """Run the simulated rig on ``bus_spec`` until ``duration_s`` (or ``stop_event``).

    ``time_scale`` / ``max_lag_s``: pacing of real-time mode (see
    :meth:`sim.rig.SimulatedRig.run_realtime`). ``control``: lines of operator commands (e.g.
    ``sys.stdin``), read in a thread and carried out between 1 ms steps of the plant; the
    acknowledgements go to ``reply`` (stdout). Returns the summary: mode, bus, simulated and
    wall seconds, frames sent and dropped, commands received, and in real time the lateness
    percentiles (ms) and the schedule's slips.
    """
    if time_scale is not None and not realtime:
        raise ConfigError("command line", "--time-scale", "--realtime as well (accelerated mode "
                          "is not paced)", time_scale)
    if time_scale is not None and not (math.isfinite(time_scale) and 0.0 < time_scale <= 10.0):
        raise ConfigError("command line", "--time-scale", "a number in (0, 10]", time_scale)
    if max_lag_s is not None and not realtime:
        raise ConfigError("command line", "--max-lag", "--realtime as well", max_lag_s)
    if max_lag_s is not None and not (math.isfinite(max_lag_s) and max_lag_s > 0.0):
        raise ConfigError("command line", "--max-lag", "a time > 0 in s", max_lag_s)
    from rig.config.rig import load_rig_config
    from rig.config.sim import load_faults, load_plant_config
    from sim.rig import SimulatedRig, parse_fault_spec

    scale = 1.0 if time_scale is None else time_scale
    fault_list = [parse_fault_spec(spec) for spec in faults]
    if faults_path is not None:
        fault_list.extend(load_faults(faults_path))
    config = load_rig_config(rig_path)
    db = config.load_dbc()
    plant = load_plant_config(plant_path)
    stop = stop_event or threading.Event()
    bus = _open(bus_spec, realtime)
    try:
        with SimulatedRig(bus, db, config.raw, plant_config=plant, seed=seed,
                          faults=fault_list) as rig:
            if stack is not None:
                rig.set_disk_stack(stack)
            operator = None if control is None else ControlChannel(
                rig, control, reply if reply is not None else sys.stdout, stop)
            between = None if operator is None else operator.between
            if on_started is not None:
                on_started(rig)
            wall0 = time.perf_counter()
            summary: dict[str, Any] = {"mode": "realtime" if realtime else "accelerated",
                                       "bus": bus_spec}
            if realtime:
                report = rig.run_realtime(duration_s=duration_s, stop_event=stop,
                                          time_scale=scale, max_lag_s=max_lag_s,
                                          between=between)
                summary.update(
                    time_scale=scale,
                    p50_lateness_ms=report.p50_lateness_s * 1e3,
                    p99_lateness_ms=report.p99_lateness_s * 1e3,
                    max_lateness_ms=report.max_lateness_s * 1e3,
                    slips=report.slips,
                    slipped_s=report.slipped_s,
                )
            else:
                end = None if duration_s is None else rig.time_s + duration_s
                while not stop.is_set() and (end is None or rig.time_s < end - 1e-9):
                    if between is not None:
                        between()
                        if stop.is_set():
                            break
                    step = CHUNK_S if end is None else min(CHUNK_S, end - rig.time_s)
                    rig.advance(step)
            summary.update(
                sim_s=rig.time_s,
                wall_s=time.perf_counter() - wall0,
                frames=rig.frames_sent,
                dropped=rig.frames_dropped,
                commands=rig.commands_received,
                stack=rig.disk_stack,
            )
            return summary
    finally:
        bus.shutdown()


class ControlChannel:
    """Operator commands for a running simulated rig, one a line (``--control stdin``).

    A daemon thread reads the lines; :meth:`between` (called by the run loop between steps of
    the plant) carries them out and acknowledges each on ``reply``: ``rig sim: stack N``,
    ``rig sim: fault SPEC`` (the spec on the rig's clock), ``rig sim: paused``, ``rig sim:
    resumed``, ``rig sim: status ...``, ``rig sim: quit``; a bad line gets ``rig sim: control
    error: ...`` and the rig runs on. While paused, :meth:`between` blocks: no frame is sent
    and simulated time stands still. The end of the input (Ctrl-D, or the process that fed
    it gone) stops the rig like ``quit``: no orphaned simulator keeps talking on the bus.
    """

    def __init__(self, rig: Any, lines: Iterable[str], reply: TextIO,
                 stop: threading.Event) -> None:
        self.rig = rig
        self.reply = reply
        self.stop = stop
        self.paused = False
        self._lines: queue.Queue[str | None] = queue.Queue()
        threading.Thread(target=self._read, args=(lines,), name="rig-sim-control",
                         daemon=True).start()

    def _read(self, lines: Iterable[str]) -> None:
        try:
            for line in lines:
                self._lines.put(line)
        except (OSError, ValueError):  # the input closed under us
            pass
        self._lines.put(None)  # end of input

    def _say(self, text: str) -> None:
        try:
            print(f"rig sim: {text}", file=self.reply, flush=True)
        except (OSError, ValueError):
            pass

    def between(self) -> bool:
        """Carry out the commands that came in; block while paused. True if time stood still."""
        if self._lines.empty() and not self.paused:
            return False  # the common case, before every 1 ms of plant
        stood_still = self.paused
        while not self.stop.is_set():
            try:
                line = self._lines.get(timeout=0.05) if self.paused else self._lines.get_nowait()
            except queue.Empty:
                if not self.paused:
                    break
                continue
            self._execute(line)
            stood_still = stood_still or self.paused
        return stood_still

    def _execute(self, line: str | None) -> None:
        from sim.rig import parse_fault_spec

        if line is None:
            self._say("end of input: quit")
            self.paused = False
            self.stop.set()
            return
        line = line.strip()
        word, _, rest = line.partition(" ")
        rest = rest.strip()
        try:
            if not word or word.startswith("#"):
                return
            if word == "stack":
                try:
                    n = int(rest)
                except ValueError:
                    raise ConfigError("rig sim --control", "stack", "an integer number of disks",
                                      rest or "nothing") from None
                self.rig.set_disk_stack(n)
                self._say(f"stack {n}")
            elif word == "fault":
                name, relative, tail = rest.partition("@+")
                if relative:  # NAME@+T...: T seconds from now on the rig's clock
                    offset, colon, more = tail.partition(":")
                    try:
                        at = self.rig.time_s + float(offset)
                    except ValueError:
                        raise ConfigError("rig sim --control", "fault NAME@+T", "a time in s",
                                          offset) from None
                    rest = f"{name}@{at:.6f}{colon}{more}"
                self.rig.add_fault(parse_fault_spec(rest))
                self._say(f"fault {rest}")
            elif word == "pause":
                self.paused = True
                self._say(f"paused at {self.rig.time_s:.3f} s")
            elif word == "resume":
                self.paused = False
                self._say(f"resumed at {self.rig.time_s:.3f} s")
            elif word == "status":
                self._say(f"status time {self.rig.time_s:.3f} s, stack {self.rig.disk_stack}, "
                          f"frames {self.rig.frames_sent}, dropped {self.rig.frames_dropped}, "
                          f"commands {self.rig.commands_received}, "
                          f"{'paused' if self.paused else 'running'}")
            elif word == "quit":
                self._say("quit")
                self.paused = False
                self.stop.set()
            else:
                raise ConfigError("rig sim --control", "command", CONTROL_COMMANDS, line)
        except (RigError, SimError) as err:
            self._say(f"control error: {err}")


def run(args: argparse.Namespace) -> int:
    stop = threading.Event()
    previous: dict[signal.Signals, Any] = {}
    if threading.current_thread() is threading.main_thread():
        for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
            previous[sig] = signal.signal(sig, lambda *_: stop.set())

    def started(rig: Any) -> None:
        mode = "accelerated"
        if args.realtime:
            mode = "real time" if args.time_scale in (None, 1.0) else (
                f"paced at {args.time_scale:g} simulated s per wall s")
        control = "; commands on stdin" if args.control else ""
        print(f"rig sim: running on {args.bus} ({mode}, stack {rig.disk_stack}{control}); "
              "Ctrl-C stops", file=sys.stderr, flush=True)

    try:
        summary = run_sim(
            args.bus, duration_s=args.duration, realtime=args.realtime, faults=args.fault,
            faults_path=args.faults, seed=args.seed, stack=args.stack, rig_path=args.rig, plant_path=args.plant,
            stop_event=stop, on_started=started, time_scale=args.time_scale,
            max_lag_s=args.max_lag, control=sys.stdin if args.control == "stdin" else None,
            reply=sys.stdout,
        )
    finally:
        for stopped, handler in previous.items():
            signal.signal(stopped, handler)
    if args.json:
        print(json.dumps(summary))
        return 0
    line = (f"rig sim: {summary['mode']} on {summary['bus']}: {summary['sim_s']:.3f} sim s in "
            f"{summary['wall_s']:.3f} wall s, {summary['frames']} frames sent, "
            f"{summary['dropped']} dropped, {summary['commands']} commands received")
    print(line, file=sys.stdout)
    if args.realtime:
        print(f"rig sim: frame lateness against schedule: p50 {summary['p50_lateness_ms']:.3f} ms, "
              f"p99 {summary['p99_lateness_ms']:.3f} ms, max {summary['max_lateness_ms']:.3f} ms"
              f"; schedule slipped {summary['slips']} times, {summary['slipped_s']:.3f} s in all")
    return 0
