"""``rig monitor``: a live table of the decoded readings and health of every device on a bus.

    rig monitor --bus socketcan:can0
    rig monitor --bus sim --duration 5 --json     # for scripts: the last snapshot as JSON

With ``--bus sim`` the built-in simulated rig runs in real time (paced to the wall clock in a
thread). The monitor never sends a command frame. Ctrl-C ends it.
"""

from __future__ import annotations

import argparse
import json
import math
import time
from dataclasses import fields, is_dataclass
from typing import Any

from rig.commands.check import add_session_arguments, open_listening_session

_NOT_READINGS = {"t_s", "rx_time_s", "counter"}
#: Raw device outputs and the status, left out of the table (they are in --json).
_RAW_SUFFIXES = ("_V", "_mV", "status")


def readings(sample: Any) -> dict[str, Any]:
    """The fields of a sample that are readings (times and counter left out)."""
    if sample is None or not is_dataclass(sample):
        return {}
    return {f.name: getattr(sample, f.name) for f in fields(sample)
            if f.name not in _NOT_READINGS}


def _json_value(value: Any) -> Any:
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def snapshot(session: Any, rates: dict[str, float]) -> dict[str, Any]:
    """Readings and health of every device now (JSON-ready)."""
    now = session.now()
    devices = {}
    for name, driver in session.drivers.drivers.items():
        latest = driver.latest
        h = driver.health
        devices[name] = {
            "t_s": None if latest is None else latest.t_s,
            "readings": {k: _json_value(v) for k, v in readings(latest).items()},
            "rate_hz": round(rates.get(name, 0.0), 2),
            "frames": h.frames,
            "lost": h.lost,
            "out_of_range": h.out_of_range,
            "saturated": h.saturated,
            "decode_errors": h.decode_errors + h.wrong_length,
            "stale": driver.is_stale(now),
            "node_state": driver.node_state,
        }
    return {"bus_spec": session.spec, "now_s": now, "devices": devices,
            "bus": dict(session.drivers.report()["bus"])}


def _format(value: Any) -> str:
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, float):
        return "nan" if math.isnan(value) else f"{value:.5g}"
    return str(value)


def render(snap: dict[str, Any]) -> Any:
    from rich.table import Table

    now = snap["now_s"]
    when = time.strftime("%H:%M:%S", time.localtime(now)) if now > 1e9 else f"t = {now:.3f} s"
    table = Table(title=f"rig monitor {snap['bus_spec']}  {when}")
    table.add_column("device", no_wrap=True)
    table.add_column("readings", no_wrap=True, min_width=22)
    for column in ("Hz", "frames", "lost", "oor", "sat", "err", "state"):
        table.add_column(column, justify="right", no_wrap=True)
    for name, d in snap["devices"].items():
        text = "\n".join(f"{k} {_format(v)}" for k, v in d["readings"].items()
                         if not k.endswith(_RAW_SUFFIXES)) or "-"
        status = d["readings"].get("status", 0)
        state = "STALE" if d["stale"] else ("ok" if not status else f"status {status}")
        table.add_row(name, text, f"{d['rate_hz']:.1f}", str(d["frames"]), str(d["lost"]),
                      str(d["out_of_range"]), str(d["saturated"]), str(d["decode_errors"]),
                      state, style="red" if d["stale"] else None)
    return table


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_session_arguments(parser, default_duration=None)
    parser.add_argument("--refresh-hz", type=float, default=4.0, help="table refresh rate")


def run(args: argparse.Namespace) -> int:
    from rich.console import Console
    from rich.live import Live

    period_s = 1.0 / max(0.5, min(args.refresh_hz, 30.0))
    console = Console()
    with open_listening_session(args, realtime_sim=True) as session:
        previous = {n: d.health.frames for n, d in session.drivers.drivers.items()}
        rates: dict[str, float] = {}
        wall_start = time.monotonic()
        last = None

        def tick() -> dict[str, Any]:
            t0 = session.now()
            session.sleep(period_s)
            dt = session.now() - t0
            for n, d in session.drivers.drivers.items():
                # samples per second (the dynamometer sends two frames per sample)
                frames = d.health.frames
                rates[n] = (frames - previous[n]) / max(1, len(d.frames)) / dt if dt > 0 else 0.0
                previous[n] = frames
            return snapshot(session, rates)

        def running() -> bool:
            return args.duration is None or time.monotonic() - wall_start < args.duration

        try:
            if args.json:
                while running():
                    last = tick()
            else:
                with Live(render(snapshot(session, rates)), console=console,
                          refresh_per_second=max(1.0, args.refresh_hz)) as live:
                    while running():
                        last = tick()
                        live.update(render(last))
        except KeyboardInterrupt:
            pass
        if last is None:
            last = snapshot(session, rates)
    if args.json:
        print(json.dumps(last, indent=2))
    return 0
