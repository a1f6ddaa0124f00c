"""``rig info PATH [--json]``: summary of a recording."""

from __future__ import annotations

import argparse
import json


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("path", help="the recording (.mcap)")
    parser.add_argument("--json", action="store_true", help="print the summary as JSON")


def run(args: argparse.Namespace) -> int:
    from rig.recording.reader import open_recording

    with open_recording(args.path) as rec:
        summary = rec.summary()
        metadata = rec.metadata()
    if args.json:
        print(json.dumps(summary, indent=2))
        return 0
    print(f"{summary['path']}")
    print(
        f"  duration   {summary['duration_s']:.3f} s  "
        f"({summary['start_s']:.6f} .. {summary['end_s']:.6f})"
    )
    print(f"  frames     {summary['frames']}")
    print("  channels")
    width = max((len(t) for t in summary["channels"]), default=0)
    for topic, ch in summary["channels"].items():
        print(f"    {topic:<{width}}  {ch['messages']:>9} messages  {ch['schema']}")
    for name in ("session", "software", "rig", "protocol"):
        if name in metadata:
            values = ", ".join(f"{k}={_short(v)}" for k, v in metadata[name].items() if v)
            print(f"  {name:<10} {values}")
    others = [n for n in summary["metadata"] if n not in ("session", "software", "rig", "protocol")]
    if others:
        print(f"  metadata   also {', '.join(others)}")
    print(f"  attachments {', '.join(summary['attachments']) or 'none'}")
    return 0


def _short(value: str, limit: int = 60) -> str:
    """A metadata value cut for the terminal (``--json`` has the full values)."""
    return value if len(value) <= limit else value[: limit - 3] + "..."
