"""``rig info PATH [--json]``: summary of a recording."""

from __future__ import annotations

import argparse
import json
import unicodedata


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("path", help="the recording (.mcap)")
    parser.add_argument("--json", action="store_true", help="print the summary as JSON")


def safe(text: object) -> str:
    """``text`` with control and bidi-override characters escaped (``\\x1b``, ``\\u202e``):
    a recording's metadata cannot move the cursor, recolour or rewrite the terminal."""
    out = []
    for ch in str(text):
        code = ord(ch)
        if code < 0x20 or 0x7F <= code < 0xA0 or unicodedata.category(ch) in ("Cf", "Zl", "Zp"):
            out.append(f"\\x{code:02x}" if code < 0x100 else f"\\u{code:04x}")
        else:
            out.append(ch)
    return "".join(out)


def run(args: argparse.Namespace) -> int:
    from rig.recording.reader import open_recording

    with open_recording(args.path) as rec:
        summary = rec.summary()
        metadata = rec.metadata()
    if args.json:
        print(json.dumps(summary, indent=2))
        return 0
    print(safe(summary["path"]))
    print(
        f"  duration   {summary['duration_s']:.3f} s  "
        f"({summary['start_s']:.6f} .. {summary['end_s']:.6f})"
    )
    bus_clock = metadata.get("clock", {}).get("bus_clock", "")
    print(f"  started    {summary['start_utc']}"
          + (f"  (bus clock: {safe(bus_clock)})" if bus_clock else ""))
    print(f"  frames     {summary['frames']}")
    print("  channels")
    width = max((len(t) for t in summary["channels"]), default=0)
    for topic, ch in summary["channels"].items():
        print(f"    {safe(topic):<{width}}  {ch['messages']:>9} messages  {safe(ch['schema'])}")
    for name in ("session", "software", "rig", "protocol"):
        if name in metadata:
            values = ", ".join(
                f"{safe(k)}={_short(safe(v))}" for k, v in metadata[name].items() if v
            )
            print(f"  {name:<10} {values}")
    others = [n for n in summary["metadata"] if n not in ("session", "software", "rig", "protocol")]
    if others:
        print(f"  metadata   also {', '.join(map(safe, others))}")
    print(f"  attachments {', '.join(map(safe, summary['attachments'])) or 'none'}")
    return 0


def _short(value: str, limit: int = 60) -> str:
    """A metadata value cut for the terminal (``--json`` has the full values)."""
    return value if len(value) <= limit else value[: limit - 3] + "..."
