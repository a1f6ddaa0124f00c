"""``rig bus-load``: expected bus utilisation from the DBC cycle times at the configured bitrate.

Bits per frame are the worst case with bit stuffing (Davis, Burns, Bril, Lukkien 2007, eq. 1):
standard 11-bit ids ``8n + 47 + floor((34 + 8n - 1) / 4)``, extended 29-bit ids
``8n + 67 + floor((54 + 8n - 1) / 4)``, n the data bytes; the 3-bit interframe space is
included. The load of a message is ``rate_hz * bits_per_frame / bitrate``. Exit status 1 if
the total exceeds :data:`MAX_TOTAL_LOAD`.
"""

from __future__ import annotations

import argparse
import json
from typing import Any

#: Design limit of the rig's bus: total load at most 60 % of the bitrate.
MAX_TOTAL_LOAD = 0.6


def worst_case_bits(n_bytes: int, extended: bool = False) -> int:
    """Worst-case bits on the wire of one data frame of ``n_bytes`` (stuffing, IFS included)."""
    if not 0 <= n_bytes <= 8:
        raise ValueError(f"classic CAN frames carry 0..8 bytes, got {n_bytes}")
    if extended:
        return 8 * n_bytes + 67 + (54 + 8 * n_bytes - 1) // 4
    return 8 * n_bytes + 47 + (34 + 8 * n_bytes - 1) // 4


def bus_load(db: Any, bitrate_bps: int) -> dict[str, Any]:
    """``{"bitrate_bps", "messages": [{name, id, rate_hz, bits_per_frame, load}], "total_load"}``.

    Messages without a cycle time (event-driven) are listed with rate 0.
    """
    messages = []
    for message in sorted(db.messages, key=lambda m: m.frame_id):
        rate_hz = 1000.0 / message.cycle_time if message.cycle_time else 0.0
        bits = worst_case_bits(message.length, bool(message.is_extended_frame))
        messages.append({
            "name": message.name,
            "id": message.frame_id,
            "id_hex": f"0x{message.frame_id:03X}",
            "sender": ",".join(message.senders),
            "rate_hz": rate_hz,
            "bits_per_frame": bits,
            "bits_per_s": rate_hz * bits,
            "load": rate_hz * bits / bitrate_bps,
        })
    total = sum(m["bits_per_s"] for m in messages) / bitrate_bps
    return {"bitrate_bps": bitrate_bps, "messages": messages, "total_load": total,
            "max_total_load": MAX_TOTAL_LOAD, "ok": total <= MAX_TOTAL_LOAD}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--config", default=None, help="rig config (default config/rig.yaml)")
    parser.add_argument("--bitrate", type=int, default=None,
                        help="bit/s (default: bus.bitrate_bps of the rig config)")
    parser.add_argument("--json", action="store_true", help="machine-readable output")


def run(args: argparse.Namespace) -> int:
    from rig.config.rig import load_rig_config
    from rig.errors import ConfigError

    config = load_rig_config(args.config)
    bitrate = args.bitrate if args.bitrate is not None else config.bitrate_bps
    if bitrate <= 0:
        raise ConfigError("--bitrate", "--bitrate", "a positive number of bit/s", bitrate)
    report = bus_load(config.load_dbc(), bitrate)
    if args.json:
        print(json.dumps(report, indent=2))
    else:
        from rich.console import Console
        from rich.table import Table

        table = Table(title=f"{config.dbc_path.name} at {bitrate / 1e6:g} Mbit/s "
                            "(worst-case stuffing)")
        for column in ("id", "message", "sender", "rate Hz", "bits/frame", "load"):
            table.add_column(column, justify="left" if column in ("message", "sender")
                             else "right")
        for m in report["messages"]:
            table.add_row(m["id_hex"], m["name"], m["sender"], f"{m['rate_hz']:g}",
                          str(m["bits_per_frame"]), f"{100 * m['load']:.2f} %")
        table.add_row("", "total", "", "", "", f"{100 * report['total_load']:.2f} %",
                      style="bold")
        Console().print(table)
        if not report["ok"]:
            print(f"total load above the {100 * MAX_TOTAL_LOAD:.0f} % design limit")
    return 0 if report["ok"] else 1
