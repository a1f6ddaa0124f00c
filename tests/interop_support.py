"""Shared by the interop tests: a fresh ``rig run tob`` recording of the sample's protocol."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SAMPLE = ROOT / "recordings" / "sample" / "tob-sample.mcap"
SAMPLE_PROTOCOL = ROOT / "recordings" / "sample" / "tob-sample.yaml"


def run_tob(out: Path) -> Path:
    """Run ``rig run tob`` (the sample's 12 s protocol, simulated rig, accelerated) in a child
    process; returns the recording's path."""
    proc = subprocess.run(
        [sys.executable, "-m", "rig", "run", "tob", "--protocol", str(SAMPLE_PROTOCOL),
         "--out", str(out), "--no-live", "--seed", "1", "--json"],
        cwd=ROOT, capture_output=True, text=True, timeout=300, check=False,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    return Path(json.loads(proc.stdout)["recording"])
