"""``rig replay PATH``: a recording to the rerun viewer, an .rrd file, a web viewer, or a bus.

    rig replay rec.mcap                      # the viewer (where there is a display)
    rig replay rec.mcap --rrd out.rrd        # as fast as possible, to a file
    rig replay rec.mcap --serve              # web viewer on 127.0.0.1:9090 (Ctrl-C to stop)
    rig replay rec.mcap --to-bus socketcan:vcan0 [--speed 2] [--allow-actuation]

``--from``/``--to`` are seconds from the start of the recording. On a bus, motor commands
(MOTOR_CMD) are not sent unless ``--allow-actuation`` is given.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import sys
from typing import Any


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("path", help="the recording (.mcap)")
    where = parser.add_mutually_exclusive_group()
    where.add_argument("--rrd", metavar="OUT", help="write an .rrd file, as fast as possible")
    where.add_argument(
        "--serve",
        action="store_true",
        help="serve a web viewer on 127.0.0.1 (gRPC --grpc-port, web --web-port)",
    )
    where.add_argument(
        "--to-bus", metavar="SPEC", help="re-emit the raw frames on a bus, like canplayer"
    )
    parser.add_argument("--force", action="store_true", help="replace an existing --rrd file")
    parser.add_argument("--json", action="store_true", help="print the summary as JSON")
    parser.add_argument(
        "--speed",
        default=None,
        help="replay speed factor (default 1 to the viewer and a bus; "
        "--rrd runs as fast as possible)",
    )
    parser.add_argument(
        "--from", dest="start_s", default=None, help="start, s from the beginning"
    )
    parser.add_argument("--to", dest="end_s", default=None, help="end, s from the beginning")
    parser.add_argument(
        "--allow-actuation",
        action="store_true",
        help="--to-bus: also send actuator frames (motor commands)",
    )
    parser.add_argument(
        "--rate",
        default="200",
        help="viewer: at most this many points per second per series, as the live view "
        "(default 200; 0 = every sample)",
    )
    parser.add_argument("--grpc-port", type=int, default=9876)
    parser.add_argument("--web-port", type=int, default=9090)


def run(args: argparse.Namespace) -> int:
    from rig.commands.flags import number, rrd_path, time_window
    from rig.output import atomic_output

    if args.speed is not None and args.speed.strip().lower() in ("inf", "+inf", "infinity"):
        speed: float | None = math.inf  # as fast as possible: the one non-finite value that fits
    else:
        speed = number("--speed", args.speed, "a factor > 0", minimum=0.0, strict=True)
    args.start_s, args.end_s = time_window(args.start_s, args.end_s)
    args.speed = speed
    args.rate = number("--rate", args.rate, "points per second >= 0", minimum=0.0)
    if args.rrd:
        rrd_path(args.rrd, force=args.force, inputs=(args.path,))
        with atomic_output(args.rrd, force=args.force, inputs=(args.path,)) as tmp:
            return _run(args, tmp)
    return _run(args, None)


def _print(args: argparse.Namespace, summary: dict[str, Any], line: str) -> None:
    print(json.dumps(summary) if args.json else line)


def _run(args: argparse.Namespace, rrd: Any) -> int:
    from rig.recording.to_bus import replay_to_bus

    if args.to_bus:
        from rig.session.bus import open_bus

        bus = open_bus(args.to_bus)
        try:
            report = replay_to_bus(
                args.path,
                bus,
                start_s=args.start_s,
                end_s=args.end_s,
                speed=args.speed or 1.0,
                allow_actuation=args.allow_actuation,
            )
        finally:
            bus.shutdown()
        _print(args, {"bus": args.to_bus, "frames": report.frames,
                      "refused_actuator_frames": report.refused_actuator_frames,
                      "recording_s": report.recording_s, "wall_s": report.wall_s},
               f"{args.to_bus}: sent {report.frames} frames of {report.recording_s:.3f} s in "
               f"{report.wall_s:.3f} s")
        if report.refused_actuator_frames:
            print(
                f"refused {report.refused_actuator_frames} actuator frames (motor commands); "
                "give --allow-actuation to send them",
                file=sys.stderr,
            )
        return 0

    from rig.view.serve import stop_on_signals

    with stop_on_signals() if args.serve else contextlib.nullcontext():
        return _to_view(args, rrd)


def _to_view(args: argparse.Namespace, rrd: Any) -> int:
    from rig.errors import RigError
    from rig.view.liveview import LiveView
    from rig.view.replay import replay_to_view
    from rig.view.serve import wait_until_interrupted

    if args.rrd:
        sink, speed = "rrd", args.speed
    elif args.serve:
        sink, speed = "serve", args.speed or 1.0
    else:
        from rig.view.serve import has_display

        if not has_display():
            raise RigError("no display for the viewer: use --rrd OUT or --serve")
        sink, speed = "spawn", args.speed or 1.0
    view = LiveView(
        str(args.path),
        sink=sink,
        rrd_path=rrd,
        grpc_port=args.grpc_port,
        web_port=args.web_port,
        display_rate_hz=None,
    )
    if not view.enabled:
        raise RigError(view.warning or "the live view could not start")
    try:
        if sink == "serve":
            print(f"web viewer: {view.web_url}  (Ctrl-C to stop)", file=sys.stderr)
        report = replay_to_view(
            args.path,
            view,
            start_s=args.start_s,
            end_s=args.end_s,
            speed=speed,
            display_rate_hz=args.rate or None,
        )
        points = sum(report.points.values())
        _print(args, {"sink": sink, "rrd": args.rrd, "frames": report.frames,
                      "points": points, "events": report.events, "steps": report.steps,
                      "recording_s": report.recording_s, "wall_s": report.wall_s},
               f"{args.rrd or sink}: {report.frames} frames -> {points} points, "
               f"{report.events} events, {report.steps} steps; "
               f"{report.recording_s:.2f} s of recording in {report.wall_s:.2f} s"
               + (f" ({report.speedup:.0f}x real time)" if math.isfinite(report.speedup) else ""))
        if sink == "serve":
            wait_until_interrupted(
                f"replay done; web viewer still at {view.web_url}  (Ctrl-C to stop)"
            )
    finally:
        view.close()
    if view.warning:
        raise RigError(view.warning)
    return 0
