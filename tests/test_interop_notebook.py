"""The example notebook (docs/recording-notebook.ipynb) runs, in a kernel of this venv's python.

Executed with nbclient in a kernel whose spec is written here (argv: this interpreter), so a
system-wide ``python3`` kernel cannot stand in for the venv. Its plots exist and the mean TOB
it recomputes from the samples of each step's window agrees with the step results the run
engine wrote.
"""

from __future__ import annotations

import json
import re
import sys
from pathlib import Path

import pytest

from rig.recording.reader import open_recording
from tests.interop_support import ROOT, SAMPLE

NOTEBOOK = ROOT / "docs" / "recording-notebook.ipynb"


def _kernel_spec(where: Path) -> str:
    name = "aberdeen-rig-venv"
    spec = where / "kernels" / name
    spec.mkdir(parents=True)
    (spec / "kernel.json").write_text(json.dumps({
        "argv": [sys.executable, "-m", "ipykernel_launcher", "-f", "{connection_file}"],
        "display_name": "aberdeen-rig venv", "language": "python"}))
    return name


def test_the_example_notebook_runs(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    nbformat = pytest.importorskip("nbformat")
    nbclient = pytest.importorskip("nbclient")
    pytest.importorskip("ipykernel")
    monkeypatch.setenv("JUPYTER_PATH", str(tmp_path))
    monkeypatch.setenv("MPLBACKEND", "module://matplotlib_inline.backend_inline")
    nb = nbformat.read(NOTEBOOK, as_version=4)
    client = nbclient.NotebookClient(nb, kernel_name=_kernel_spec(tmp_path), timeout=300,
                                     resources={"metadata": {"path": str(NOTEBOOK.parent)}})
    client.execute()
    outputs = [o for cell in nb.cells if cell.cell_type == "code" for o in cell.outputs]
    text = "".join(o.get("text", "") for o in outputs if o.output_type == "stream")
    assert f"kernel: {sys.executable}" in text
    images = [o for o in outputs if o.output_type == "display_data" and "image/png" in o.data]
    assert len(images) == 2  # TOB and speed over time; TOB vs speed
    means = {int(i): float(v) for i, v in re.findall(r"step (\d+): .* mean TOB ([-\d.]+) N m",
                                                      text)}
    with open_recording(SAMPLE) as rec:
        steps = [m for _, m in rec.messages("/results/steps")]
    assert sorted(means) == [s["step_index"] for s in steps]
    for step in steps:
        assert means[step["step_index"]] == pytest.approx(step["tob_mean_Nm"], rel=5e-3)
