"""``rig recover PATH -o OUT``: rebuild a truncated recording (e.g. after kill -9)."""

from __future__ import annotations

import argparse
import json


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("path", help="the truncated or unfinished recording (.mcap)")
    parser.add_argument("-o", "--output", required=True, help="the rebuilt recording to write")
    parser.add_argument("--json", action="store_true", help="print the report as JSON")


def run(args: argparse.Namespace) -> int:
    from rig.recording.reader import recover_recording

    report = recover_recording(args.path, args.output)
    if args.json:
        print(json.dumps(report, indent=2))
        return 0
    print(f"{report['source']} -> {report['output']}")
    print(
        f"  read {report['recovered_bytes']} of {report['file_bytes']} bytes: {report['stopped']}"
    )
    span = ""
    if report["start_s"] is not None:
        span = f", {report['start_s']:.3f} .. {report['end_s']:.3f} s"
    print(f"  recovered {report['chunks']} chunks, {report['frames']} frames{span}")
    for topic, n in sorted(report["messages"].items()):
        print(f"    {topic}: {n} messages")
    print(
        f"  metadata: {', '.join(report['metadata']) or 'none'}; "
        f"attachments: {', '.join(report['attachments']) or 'none'}"
    )
    return 0
