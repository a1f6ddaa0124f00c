"""``import rig`` defers python-can's asammdf import (rig/_mf4.py), and MF4 still works."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

pytest.importorskip("asammdf")


def _python(code: str) -> str:
    done = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True,
                          text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    return done.stdout.strip()


def test_import_rig_leaves_asammdf_and_pandas_unloaded() -> None:
    out = _python("import sys, rig, can, rig.commands.run, rig.session.clock; "
                  "print('asammdf' in sys.modules, 'pandas' in sys.modules)")
    assert out == "False False"
    # the check is real: python-can alone imports asammdf (and pandas) with can
    assert _python("import sys, can; print('asammdf' in sys.modules)") == "True"


@pytest.mark.parametrize("how", ["logger", "direct"])
def test_python_cans_mf4_writes_and_reads_after_import_rig(tmp_path: Path, how: str) -> None:
    """can.Logger / can.MF4Writer and can.LogReader / can.MF4Reader, as python-can binds
    them, write and read an MF4 after ``import rig`` (asammdf loaded on first use)."""
    path = tmp_path / "frames.mf4"
    out = _python(f"""
import sys, rig, can
assert 'asammdf' not in sys.modules
msgs = [can.Message(timestamp=1.0 + i / 1000, arbitration_id=0x100 + i, data=bytes([i] * 8),
                    is_extended_id=False) for i in range(40)]
writer = can.Logger({str(path)!r}) if {how!r} == 'logger' else can.MF4Writer({str(path)!r})
for m in msgs:
    writer.on_message_received(m)
writer.stop()
reader = can.LogReader({str(path)!r}) if {how!r} == 'logger' else can.MF4Reader({str(path)!r})
back = list(reader)
print(len(back), [(m.arbitration_id, bytes(m.data), round(m.timestamp, 6)) for m in back]
      == [(m.arbitration_id, bytes(m.data), round(m.timestamp, 6)) for m in msgs])
""")
    assert out == "40 True"
