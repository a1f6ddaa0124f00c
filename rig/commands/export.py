"""``rig export PATH --format candump|blf|asc|csv -o OUT``."""

from __future__ import annotations

import argparse


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from rig.recording.export import FORMATS

    parser.add_argument("path", help="the recording (.mcap)")
    parser.add_argument(
        "--format",
        required=True,
        choices=FORMATS,
        help="candump .log, BLF, ASC (raw frames, python-can writers) or csv "
        "(decoded device samples)",
    )
    parser.add_argument("-o", "--output", required=True, help="file to write")
    parser.add_argument(
        "--channel", default="can0", help="channel name in candump lines (default can0)"
    )
    parser.add_argument("--device", action="append", help="csv: only this device (repeatable)")
    parser.add_argument(
        "--from", dest="start_s", type=float, help="seconds from the start (raw formats)"
    )
    parser.add_argument(
        "--to", dest="end_s", type=float, help="seconds from the start (raw formats)"
    )


def run(args: argparse.Namespace) -> int:
    from rig.recording.export import export_csv, export_frames

    if args.format == "csv":
        counts = export_csv(args.path, args.output, args.device)
        print(
            f"{args.output}: {sum(counts.values())} samples "
            f"({', '.join(f'{d} {n}' for d, n in counts.items())})"
        )
        return 0
    n = export_frames(
        args.path,
        args.output,
        args.format,
        channel=args.channel,
        start_s=args.start_s,
        end_s=args.end_s,
    )
    print(f"{args.output}: {n} frames ({args.format})")
    return 0
