"""Benchmark: the live view's work per sample batch of an accelerated session.

    .venv/bin/python bench/bench_liveview.py [--protocol PATH] [--against LIVEVIEW_PY]

Runs the protocol (default: the quick one, as ``make demo``) without the live view, keeping
every sample batch the drivers publish (what ``LiveView.watch`` would get, in order), then
feeds them to a ``LiveView`` with the ``.rrd`` sink, on one thread, and prints the thread CPU
per batch. With ``--against`` (another version's ``rig/view/liveview.py``, e.g. from a
``git worktree`` of an older commit) the two views get the same batches, alternating in
blocks of 5,000 (so that the machine's changing speed falls on both alike), and both files'
sizes are printed.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

BLOCK = 5000


def _capture(protocol: str, out: Path) -> list[tuple[str, Any]]:
    from rig.commands.run import TobRunOptions, run_tob

    captured: list[tuple[str, Any]] = []

    class _Capture:
        """A stand-in view: takes the batches, draws nothing (``options.view``)."""

        def watch(self, driver: Any, device: str) -> Any:
            return driver.subscribe(lambda sample: None,
                                    on_batch=lambda batch: captured.append((device, batch)))

        def __getattr__(self, name: str) -> Any:  # the sink API: every call does nothing
            return lambda *args, **kwargs: None

    run_tob(TobRunOptions(protocol=protocol, out=str(out), quiet=True, live=False,
                          keyboard=False, view=_Capture()))
    return captured


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--protocol",
                        default=str(ROOT / "config" / "protocols" / "tob-quick.yaml"))
    parser.add_argument("--against", metavar="LIVEVIEW_PY",
                        help="another rig/view/liveview.py to compare with")
    args = parser.parse_args()
    for option, path in (("--protocol", args.protocol), ("--against", args.against)):
        if path is not None and not Path(path).is_file():
            print(f"bench_liveview: {option}: no such file: {path}", file=sys.stderr)
            return 2
    with tempfile.TemporaryDirectory(prefix="bench_liveview_") as tmp:
        batches = _capture(args.protocol, Path(tmp) / "run")
        from rig.view import liveview

        modules: dict[str, Any] = {"this": liveview}
        if args.against:
            spec = importlib.util.spec_from_file_location("liveview_against", args.against)
            if spec is None or spec.loader is None:
                print(f"bench_liveview: cannot load {args.against}", file=sys.stderr)
                return 2
            other = importlib.util.module_from_spec(spec)
            spec.loader.exec_module(other)
            modules["against"] = other
        views, feeds = {}, {}
        for name, module in modules.items():
            view = module.LiveView(name, sink="rrd", rrd_path=Path(tmp) / f"{name}.rrd")
            views[name] = view
            feeds[name] = {d: view._callbacks(d)[1] for d in {d for d, _ in batches}}
        cpu = dict.fromkeys(modules, 0.0)
        for k, start in enumerate(range(0, len(batches), BLOCK)):
            block = batches[start:start + BLOCK]
            for name in (list(modules) if k % 2 == 0 else list(modules)[::-1]):
                feed = feeds[name]
                t0 = time.thread_time()
                for device, batch in block:
                    feed[device](batch)
                cpu[name] += time.thread_time() - t0
        for name, view in views.items():
            t0 = time.thread_time()
            view.close()
            cpu[name] += time.thread_time() - t0
        report = {"protocol": Path(args.protocol).name, "batches": len(batches)}
        for name in modules:
            report[f"{name}_cpu_s"] = round(cpu[name], 3)
            report[f"{name}_us_per_batch"] = round(cpu[name] / max(len(batches), 1) * 1e6, 2)
            report[f"{name}_rrd_MB"] = round((Path(tmp) / f"{name}.rrd").stat().st_size / 1e6, 2)
        print(json.dumps(report, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
