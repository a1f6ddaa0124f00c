"""``rig record --bus SPEC --out PATH [--duration S]``: log a bus to MCAP, with decoding.

Like ``can.logger``, but every frame goes to one MCAP file beside the decoded samples of the
rig's drivers. ``--bus sim`` records the built-in simulated rig (accelerated: ``--duration``
is simulated time). Ctrl-C, SIGTERM and SIGHUP finish the file (exit 130, 143, 129).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import sys
import time
from typing import Any


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--bus",
        default=None,
        help="bus spec: sim, virtual:NAME, socketcan:can0, ... "
        "(default: the bus of the rig config)",
    )
    parser.add_argument("--out", "-o", required=True, help="the MCAP file to write")
    parser.add_argument("--force", action="store_true", help="replace an existing --out file")
    parser.add_argument("--json", action="store_true", help="print the summary as JSON")
    parser.add_argument(
        "--duration",
        default=None,
        help="seconds to record (default: until Ctrl-C; required for --bus sim)",
    )
    parser.add_argument("--config", default=None, help="rig config (default config/rig.yaml)")
    parser.add_argument("--seed", type=int, default=0, help="simulated rig: random seed")
    parser.add_argument("--operator", default=None, help="operator name (default: the user)")
    parser.add_argument("--bit", default="", help="drill bit used")
    parser.add_argument("--rock", default="", help="rock sample used")
    parser.add_argument("--notes", default="", help="free notes")
    parser.add_argument("--rrd", default=None, help="also write a live view to this .rrd file")
    parser.add_argument("--view", action="store_true", help="live view in the rerun viewer")
    parser.add_argument(
        "--serve",
        action="store_true",
        help="live view served on 127.0.0.1 (gRPC 9876, web viewer 9090)",
    )


#: slice of an accelerated recording between two checks of the recorder
CHECK_EVERY_S = 0.5


def run(args: argparse.Namespace) -> int:
    from rig.signals import stop_signals

    with stop_signals():  # SIGTERM and SIGHUP finish the file like Ctrl-C
        return _checked(args)


def _checked(args: argparse.Namespace) -> int:
    from rig.commands.flags import number, rrd_path
    from rig.output import atomic_output, check_output

    duration = number("--duration", args.duration, "seconds > 0", minimum=0.0, strict=True)
    check_output(args.out, force=args.force)
    if args.rrd:
        rrd_path(args.rrd, force=args.force, inputs=(args.out,))
    with contextlib.ExitStack() as outputs:
        rrd = outputs.enter_context(atomic_output(args.rrd, force=args.force, inputs=(args.out,))) \
            if args.rrd else None
        return _run(args, duration, rrd)


def _run(args: argparse.Namespace, duration: float | None, rrd: Any) -> int:
    from rig.errors import RigError
    from rig.recording.writer import record_session
    from rig.session.core import Session
    from rig.signals import exit_code

    session = Session(args.bus, config=args.config, control=False, seed=args.seed)
    view = None
    try:
        if session.mode == "accelerated" and duration is None:
            raise RigError("--bus sim: give --duration S (simulated seconds)")
        recorder = record_session(
            session,
            args.out,
            force=args.force,
            operator_name=args.operator,
            bit=args.bit,
            rock=args.rock,
            notes=args.notes,
        )
        if args.rrd or args.view or args.serve:
            from rig.view.liveview import LiveView

            sink = "serve" if args.serve else ("rrd" if args.rrd else "spawn")
            from rig.recording.metadata import session_properties

            view = LiveView(str(args.out), sink=sink, rrd_path=rrd)
            view.show_session(session_properties(recorder.metadata))
            if view.url:
                print(f"live view: {view.web_url}", file=sys.stderr)
            for device, driver in session.drivers.drivers.items():
                view.watch(driver, device)
        start = time.monotonic()
        interrupted: KeyboardInterrupt | None = None
        try:
            _record(session, recorder, duration, start)
        except KeyboardInterrupt as err:  # Ctrl-C, SIGTERM, SIGHUP (rig.signals)
            interrupted = err
        except RigError:
            if recorder.failed is None:
                raise
            with contextlib.suppress(RigError):
                recorder.close()  # already failed: close it here, the session need not warn
        session.close()  # stops the recorder: the file is finished
        if recorder.failed is not None:  # session.close only warns: the command must fail
            raise RigError(recorder.failure_message())
        stats = recorder.stats
        wall_s = time.monotonic() - start
        if args.json:
            print(json.dumps({"path": str(args.out), "frames": stats.frames,
                              "samples": stats.samples, "wall_s": round(wall_s, 3),
                              "interrupted": interrupted is not None}))
        else:
            print(
                f"{args.out}: {stats.frames} frames, {stats.samples} samples in "
                f"{wall_s:.1f} s wall" + (" (interrupted)" if interrupted else "")
            )
        return exit_code(interrupted) if interrupted else 0
    finally:
        session.close()
        if view is not None:
            view.close()


def _record(session: Any, recorder: Any, duration: float | None, start: float) -> None:
    """Record until ``duration`` (or Ctrl-C), checking the recorder between slices: a failed
    write (ENOSPC, EIO, ...) stops the recording at once."""
    from rig.errors import RigError

    def check() -> None:
        if recorder.failed is not None:
            raise RigError(recorder.failure_message())

    if session.mode == "accelerated":
        assert duration is not None
        done = 0.0
        while done < duration:
            step = min(CHECK_EVERY_S, duration - done)
            session.sleep(step)
            done += step
            check()
        return
    deadline = None if duration is None else start + duration
    while deadline is None or time.monotonic() < deadline:
        session.sleep(0.2 if deadline is None else min(0.2, max(0.0, deadline - time.monotonic())))
        check()
