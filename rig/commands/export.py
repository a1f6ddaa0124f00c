"""``rig export PATH --format candump|blf|asc|mf4|mcap-frames|csv|csv-tables|parquet -o OUT``.

The output's suffix must match ``--format`` (.log, .blf, .asc, .mf4, .mcap, .csv); csv-tables
and parquet write a folder OUT with one table per device (``OUT/<device>.csv|.parquet``,
:mod:`rig.recording.tables`); mcap-frames writes one ``can_msgs/msg/Frame`` message per frame
(:mod:`rig.recording.can_formats`). Frames the host sends are marked Tx. ``--time`` writes frame times as recorded, relative to the first frame, or as
absolute epoch seconds (a simulated recording: its session start plus the offset).
"""

from __future__ import annotations

import argparse
import json


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from rig.recording.export import FORMATS, TIME_BASES

    parser.add_argument("path", help="the recording (.mcap)")
    parser.add_argument(
        "--format",
        required=True,
        choices=FORMATS,
        help="candump .log, BLF, ASC, MF4 (raw frames, python-can writers), mcap-frames (one "
        "ROS 2 can_msgs/msg/Frame per frame, for Foxglove and ROS 2 tools), csv (decoded "
        "samples, one table), csv-tables or parquet (a folder, one table per device)",
    )
    parser.add_argument("-o", "--output", required=True,
                        help="file to write (a folder for csv-tables and parquet)")
    parser.add_argument("--force", action="store_true", help="replace an existing OUT file")
    parser.add_argument("--json", action="store_true", help="print the summary as JSON")
    parser.add_argument(
        "--channel", default="can0", help="channel name in candump lines (default can0)"
    )
    parser.add_argument("--device", action="append",
                        help="csv, csv-tables, parquet: only this device (repeatable)")
    parser.add_argument("--from", dest="start_s", help="seconds from the start (raw formats)")
    parser.add_argument("--to", dest="end_s", help="seconds from the start (raw formats)")
    parser.add_argument(
        "--time", dest="time_base", choices=TIME_BASES, default="recorded",
        help="raw formats: frame times as recorded (default), relative to the first frame, "
        "or absolute (epoch seconds)",
    )


def run(args: argparse.Namespace) -> int:
    from rig.commands.flags import FlagError, suffix, time_window
    from rig.output import check_output
    from rig.recording.export import MCAP_FRAMES, SUFFIXES, export_csv, export_frames
    from rig.recording.tables import TABLE_FORMATS, export_tables

    start_s, end_s = time_window(args.start_s, args.end_s)
    tables = args.format in TABLE_FORMATS
    if not tables:
        suffix("-o", args.output, (SUFFIXES[args.format],), f"a {args.format} file name")
    if args.format not in ("candump", "blf", "asc", "mf4") and (
        start_s is not None or end_s is not None
    ):
        raise FlagError("--from/--to", "a raw format (candump, blf, asc, mf4)",
                        f"--format {args.format}")
    check_output(args.output, force=args.force, inputs=(args.path,), folder=tables)
    if args.format == "csv" or tables:
        if tables:
            counts = export_tables(args.path, args.output, args.format, args.device,
                                   force=args.force)
        else:
            counts = export_csv(args.path, args.output, args.device, force=args.force)
        if args.json:
            print(json.dumps({"path": str(args.output), "format": args.format,
                              "samples": sum(counts.values()), "devices": counts}))
            return 0
        print(
            f"{args.output}: {sum(counts.values())} samples "
            f"({', '.join(f'{d} {n}' for d, n in counts.items())})"
        )
        return 0
    if args.format == MCAP_FRAMES:
        from rig.recording.can_formats import export_mcap_frames

        n = export_mcap_frames(args.path, args.output, frame_id=args.channel, force=args.force)
    else:
        n = export_frames(
            args.path,
            args.output,
            args.format,
            channel=args.channel,
            start_s=start_s,
            end_s=end_s,
            force=args.force,
            time_base=args.time_base,
        )
    if args.json:
        print(json.dumps({"path": str(args.output), "format": args.format, "frames": n}))
        return 0
    print(f"{args.output}: {n} frames ({args.format})")
    return 0
