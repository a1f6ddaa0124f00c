"""``rig recover PATH -o OUT``: rebuild a truncated or damaged recording (e.g. after kill -9).

Damaged chunks are skipped and every intact chunk after them is kept; each gap is reported
(byte range, time span, frames lost, estimated from the frame rate). Nothing recovered: exit 2
and OUT is not written.
"""

from __future__ import annotations

import argparse
import json


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("path", help="the truncated, unfinished or damaged recording (.mcap)")
    parser.add_argument("-o", "--output", required=True, help="the rebuilt recording to write")
    parser.add_argument("--force", action="store_true", help="replace an existing OUT file")
    parser.add_argument("--json", action="store_true", help="print the report as JSON")


def run(args: argparse.Namespace) -> int:
    from rig.recording.recover import recover_recording

    report = recover_recording(args.path, args.output, force=args.force)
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
    if report["duplicate_chunks"]:
        print(f"  skipped {report['duplicate_chunks']} duplicate chunks")
    for gap in report["gaps"]:
        when = "time unknown"
        if gap["start_s"] is not None and gap["end_s"] is not None:
            when = f"{gap['start_s']:.3f} .. {gap['end_s']:.3f} s"
        elif gap["start_s"] is not None:
            when = f"from {gap['start_s']:.3f} s to the end"
        lost = "" if gap["frames_lost"] is None else f", about {gap['frames_lost']} frames lost"
        print(f"  gap: bytes {gap['from_byte']} .. {gap['to_byte']} ({when}{lost}): {gap['cause']}")
    for topic, n in sorted(report["messages"].items()):
        print(f"    {topic}: {n} messages")
    print(
        f"  metadata: {', '.join(report['metadata']) or 'none'}; "
        f"attachments: {', '.join(report['attachments']) or 'none'}"
    )
    return 0
