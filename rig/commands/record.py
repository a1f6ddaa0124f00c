"""``rig record --bus SPEC --out PATH [--duration S]``: log a bus to MCAP, with decoding.

Like ``can.logger``, but every frame goes to one MCAP file beside the decoded samples of the
rig's drivers. ``--bus sim`` records the built-in simulated rig (accelerated: ``--duration``
is simulated time). Ctrl-C, SIGTERM and SIGHUP finish the file (exit 130, 143, 129).
"""

from __future__ import annotations

import argparse
import sys
import time


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--bus",
        default=None,
        help="bus spec: sim, virtual:NAME, socketcan:can0, ... "
        "(default: the bus of the rig config)",
    )
    parser.add_argument("--out", "-o", required=True, help="the MCAP file to write")
    parser.add_argument(
        "--duration",
        type=float,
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


def run(args: argparse.Namespace) -> int:
    from rig.signals import stop_signals

    with stop_signals():
        return _record(args)


def _record(args: argparse.Namespace) -> int:
    from rig.errors import RigError
    from rig.recording.writer import record_session
    from rig.session.core import Session
    from rig.signals import exit_code

    if args.duration is not None and args.duration <= 0:
        raise RigError(f"--duration: expected seconds > 0, found {args.duration}")
    session = Session(args.bus, config=args.config, control=False, seed=args.seed)
    view = None
    try:
        if session.mode == "accelerated" and args.duration is None:
            raise RigError("--bus sim: give --duration S (simulated seconds)")
        recorder = record_session(
            session,
            args.out,
            operator_name=args.operator,
            bit=args.bit,
            rock=args.rock,
            notes=args.notes,
        )
        if args.rrd or args.view or args.serve:
            from rig.view.liveview import LiveView

            sink = "serve" if args.serve else ("rrd" if args.rrd else "spawn")
            view = LiveView(str(args.out), sink=sink, rrd_path=args.rrd)
            if view.url:
                print(f"live view: {view.web_url}", file=sys.stderr)
            for device, driver in session.drivers.drivers.items():
                driver.subscribe(view.sample_callback(device))
        start = time.monotonic()
        interrupted: KeyboardInterrupt | None = None
        try:
            if session.mode == "accelerated":
                session.sleep(float(args.duration))
            else:
                deadline = None if args.duration is None else start + args.duration
                while deadline is None or time.monotonic() < deadline:
                    session.sleep(
                        0.2 if deadline is None else min(0.2, max(0.0, deadline - time.monotonic()))
                    )
        except KeyboardInterrupt as err:  # Ctrl-C, SIGTERM, SIGHUP (rig.signals)
            interrupted = err
        session.close()  # stops the recorder: the file is finished
        stats = recorder.stats
        print(
            f"{args.out}: {stats.frames} frames, {stats.samples} samples in "
            f"{time.monotonic() - start:.1f} s wall" + (" (interrupted)" if interrupted else "")
        )
        return exit_code(interrupted) if interrupted else 0
    finally:
        session.close()
        if view is not None:
            view.close()
