"""``rig check``: self-test a bus: every node present, at its rate, no lost frames, in range.

    rig check --bus sim --duration 2 --json
    {"ok": true, "nodes": {"dynamometer": {"present": true, "rate_hz": 1000.0,
     "expected_hz": 1000.0, "lost": 0, "out_of_range": 0, ...}, ...}, "bus": {...}}

A node is ok when its data frames and its heartbeat were seen, its sample rate (from the
receive times) is within :data:`RATE_TOLERANCE` of the DBC rate, and no frame was lost, out
of range, undecodable or of the wrong length. The check never sends a command frame. Exit
status 0 if every node is ok, 1 otherwise (2 for a bus that cannot be opened).
"""

from __future__ import annotations

import argparse
import json
from typing import Any

#: Allowed relative deviation of a measured sample rate from the DBC rate.
RATE_TOLERANCE = 0.05


def add_session_arguments(parser: argparse.ArgumentParser, default_duration: float | None) -> None:
    """The options ``rig check`` and ``rig monitor`` share."""
    parser.add_argument("--bus", default=None,
                        help="bus spec: sim | virtual:NAME | socketcan:vcan0 | INTERFACE:CHANNEL "
                             "(default: bus.spec of the rig config)")
    parser.add_argument("--config", default=None, help="rig config (default config/rig.yaml)")
    parser.add_argument("--duration", type=float, default=default_duration,
                        help="seconds to listen" + (f" (default {default_duration:g})"
                                                    if default_duration else ""))
    parser.add_argument("--seed", type=int, default=0, help="seed of the simulated rig (sim)")
    parser.add_argument("--fault", action="append", default=[], metavar="NAME@T",
                        help="inject a fault into the simulated rig (sim only; repeatable)")
    parser.add_argument("--json", action="store_true", help="machine-readable output")


def open_listening_session(args: argparse.Namespace, *, realtime_sim: bool = False) -> Any:
    """A session that only listens (control=False) on ``args.bus``; with ``realtime_sim`` the
    built-in simulated rig (``sim``) paces itself to the wall clock."""
    from rig.errors import ConfigError
    from rig.session.core import Session

    spec = args.bus
    if args.fault and (spec or "") != "sim":
        raise ConfigError("--fault", "--fault", "--bus sim (faults are injected into the sim)",
                          spec)
    if args.duration is not None and not args.duration > 0:
        raise ConfigError("--duration", "--duration", "a number of seconds > 0", args.duration)
    return Session(spec, config=args.config, control=False, seed=args.seed,
                   faults=tuple(args.fault), realtime=realtime_sim)


class _RateMeter:
    """Counts samples of one driver with first/last receive time."""

    __slots__ = ("first_s", "last_s", "n")

    def __init__(self) -> None:
        self.n = 0
        self.first_s = 0.0
        self.last_s = 0.0

    def __call__(self, sample: Any) -> None:
        if self.n == 0:
            self.first_s = sample.rx_time_s
        self.last_s = sample.rx_time_s
        self.n += 1

    @property
    def rate_hz(self) -> float:
        span = self.last_s - self.first_s
        return (self.n - 1) / span if self.n >= 2 and span > 0 else 0.0


def check_session(session: Any, duration_s: float) -> dict[str, Any]:
    """Listen on ``session`` for ``duration_s`` (its clock) and judge every node."""
    meters = {}
    removers = []
    start = {}
    for name, driver in session.drivers.drivers.items():
        meters[name] = _RateMeter()
        removers.append(driver.subscribe(meters[name]))
        start[name] = driver.health.as_dict()
    session.sleep(duration_s)
    for remove in removers:
        remove()
    now = session.now()
    nodes: dict[str, Any] = {}
    for name, driver in session.drivers.drivers.items():
        h = driver.health.as_dict()
        delta = {k: h[k] - start[name][k] for k in h if isinstance(h[k], int)
                 and not isinstance(h[k], bool)}
        expected = 1.0 / driver.period_s
        meter = meters[name]
        present = delta["frames"] > 0
        heartbeat = delta["heartbeats"] > 0 if driver.heartbeat_frame else True
        rate_ok = abs(meter.rate_hz - expected) <= RATE_TOLERANCE * expected
        node = {
            "present": present,
            "rate_hz": round(meter.rate_hz, 3),
            "expected_hz": expected,
            "lost": delta["lost"],
            "out_of_range": delta["out_of_range"],
            "samples": meter.n,
            "heartbeat": heartbeat,
            "node_state": driver.node_state,
            "saturated": delta["saturated"],
            "status_not_ok": delta["status_not_ok"],
            "decode_errors": delta["decode_errors"],
            "wrong_length": delta["wrong_length"],
            "duplicates": delta["duplicates"],
            "stale": driver.is_stale(now),
        }
        node["ok"] = bool(present and heartbeat and rate_ok and not node["stale"]
                          and node["lost"] == 0 and node["out_of_range"] == 0
                          and node["decode_errors"] == 0 and node["wrong_length"] == 0)
        nodes[name] = node
    bus = dict(session.drivers.report()["bus"])
    return {"ok": all(n["ok"] for n in nodes.values()), "bus_spec": session.spec,
            "duration_s": duration_s, "nodes": nodes, "bus": bus}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_session_arguments(parser, default_duration=2.0)


def run(args: argparse.Namespace) -> int:
    with open_listening_session(args) as session:
        report = check_session(session, args.duration)
    if args.json:
        print(json.dumps(report, indent=2))
    else:
        _print_report(report)
    return 0 if report["ok"] else 1


def _print_report(report: dict[str, Any]) -> None:
    from rich.console import Console
    from rich.table import Table

    table = Table(title=f"rig check {report['bus_spec']} ({report['duration_s']:g} s)")
    for column in ("node", "ok", "present", "hb", "rate Hz", "nominal", "lost", "oor", "sat"):
        table.add_column(column, justify="left" if column == "node" else "right")
    for name, n in report["nodes"].items():
        table.add_row(name, "ok" if n["ok"] else "FAIL", str(n["present"]), str(n["heartbeat"]),
                      f"{n['rate_hz']:.1f}", f"{n['expected_hz']:g}", str(n["lost"]),
                      str(n["out_of_range"]), str(n["saturated"]),
                      style=None if n["ok"] else "red")
    console = Console()
    console.print(table)
    bus = report["bus"]
    console.print(f"frames received {bus['received']}, unknown {bus['unknown']}, "
                  f"error frames {bus['error_frames']}: "
                  + ("[green]ok[/green]" if report["ok"] else "[red]NOT OK[/red]"))
