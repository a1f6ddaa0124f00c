"""End to end: ``rig run tob`` with the quick protocol on the built-in simulated rig.

One run (module fixture, the same as ``make demo``), then: the outputs exist and agree, the
mean TOB of every step equals the mean recomputed independently from the recording's raw
frames over the step's averaging window (within 0.5 %), and the curves show the seed's
features (TOB grows with WOB; with speed it falls then rises; flat below 1.10 kN).
"""

from __future__ import annotations

import csv
import json
import math
import os
import resource
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import cantools
import numpy as np
import pytest
import yaml

from rig.config.plan import QUICK_PROTOCOL
from rig.recording.reader import open_recording
from rig.run.results import RESULT_COLUMNS, read_results_json

ROOT = Path(__file__).resolve().parents[1]
RIG = yaml.safe_load((ROOT / "config" / "rig.yaml").read_text())
MZ_PC_PER_NM = RIG["calibration"]["dynamometer"]["mz_pC_per_Nm"]
FZ_PC_PER_N = RIG["calibration"]["dynamometer"]["fz_pC_per_N"]
THRESHOLD_N = 1100.0  # seed: below 1.10 kN the TOB is flat in speed


@pytest.fixture(scope="module")
def quick(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    out = tmp_path_factory.mktemp("quick")
    t0 = time.perf_counter()
    cpu0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    proc = subprocess.run(
        [sys.executable, "-m", "rig.cli", "run", "tob", "--protocol", str(QUICK_PROTOCOL),
         "--out", str(out), "--json"],
        cwd=ROOT, capture_output=True, text=True, timeout=300, check=False,
    )
    wall = time.perf_counter() - t0
    cpu1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    assert proc.returncode == 0, proc.stderr[-3000:]
    doc = json.loads(proc.stdout)
    doc["_process_wall_s"] = wall
    doc["_process_cpu_s"] = (cpu1.ru_utime - cpu0.ru_utime) + (cpu1.ru_stime - cpu0.ru_stime)
    doc["_load"] = os.getloadavg()[0]
    return doc


def test_the_printed_summary_names_every_file_written(quick: dict[str, Any],
                                                     capsys: pytest.CaptureFixture[str]) -> None:
    """What ``rig run tob`` prints (without --json) names each file the run wrote, the live
    view's .rrd included (it is written beside the recording when there is no display)."""
    from rig.commands.run import _print_summary

    _print_summary({k: v for k, v in quick.items() if not k.startswith("_")})
    printed = capsys.readouterr().err
    for key in ("recording", "results_csv", "plot", "rrd"):
        assert quick[key] and str(quick[key]) in printed, key
    assert f"rerun {quick['rrd']}" in printed


def test_summary_and_files(quick: dict[str, Any]) -> None:
    for key in ("session", "recording", "results_csv", "results_json", "plot", "steps",
                "settled", "tripped", "duration_sim_s", "wall_s"):
        assert key in quick
    assert quick["steps"] == 45 and quick["tripped"] == 0
    assert quick["settled"] >= 40
    rec_dir = Path(quick["recording"]).parent
    assert rec_dir.name == quick["session"]
    for key in ("recording", "results_csv", "results_json", "plot"):
        assert Path(quick[key]).is_file() and Path(quick[key]).parent == rec_dir
    assert Path(quick["plot"]).read_bytes()[:4] == b"\x89PNG"
    assert quick["rrd"] and Path(quick["rrd"]).is_file()  # no display here: the .rrd
    with open(quick["results_csv"], newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == 45 and tuple(rows[0]) == RESULT_COLUMNS
    with open_recording(quick["recording"]) as rec:
        recorded = [m for _, m in rec.messages("/results/steps")]
        meta = rec.metadata()
        attachments = rec.attachment_names()
    assert len(recorded) == 45
    assert {"rig", "protocol", "software", "session"} <= set(meta)
    assert "protocol.yaml" in attachments and "aberdeen.dbc" in attachments


def test_quick_protocol_within_60s_wall(quick: dict[str, Any]) -> None:
    """At most 60 s of wall time for the whole command (start-up included). On a machine
    busier than its cores the wall time says little: then the CPU time must fit instead."""
    cpu, wall = quick["_process_cpu_s"], quick["_process_wall_s"]
    assert cpu <= 60.0, (cpu, wall)
    if quick["_load"] <= (os.cpu_count() or 1):
        assert wall <= 60.0, (cpu, wall, quick["_load"])


def _raw_dynamometer(recording: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(t, Fz, Mz) of every DYN_FZMZ frame, decoded with cantools from the DBC and the
    calibration of rig.yaml; t is the frame's (simulated) timestamp."""
    db = cantools.database.load_file(str(ROOT / "config" / "aberdeen.dbc"),
                                     database_format="dbc", strict=True)
    msg_def = db.get_message_by_name("DYN_FZMZ")
    t, fz, mz = [], [], []
    with open_recording(recording) as rec:
        for msg in rec.frames():
            if msg.arbitration_id != msg_def.frame_id:
                continue
            d = msg_def.decode(msg.data, decode_choices=False)
            t.append(msg.timestamp)
            fz.append(d["Dyn_FzCharge"] / FZ_PC_PER_N)
            mz.append(d["Dyn_MzCharge"] / MZ_PC_PER_NM)
    return np.array(t), np.array(fz), np.array(mz)


def test_mean_tob_equals_the_raw_frames_mean(quick: dict[str, Any]) -> None:
    t, fz, mz = _raw_dynamometer(quick["recording"])
    _, steps = read_results_json(quick["results_json"])
    for s in steps:
        sel = (t >= s.window_start_s) & (t < s.window_end_s)
        assert sel.sum() >= 0.9 * 1000 * (s.window_end_s - s.window_start_s)
        tob = mz[sel].mean()
        assert s.tob_mean_Nm == pytest.approx(tob, rel=0.005), s.step_id
        assert s.wob_mean_N == pytest.approx(fz[sel].mean(), rel=0.005)
        assert s.revolutions >= 1 and float(s.revolutions).is_integer()


def _curves(results_json: str) -> dict[float, list[tuple[float, float]]]:
    _, steps = read_results_json(results_json)
    curves: dict[float, list[tuple[float, float]]] = {}
    for s in steps:
        curves.setdefault(s.wob_nominal_N, []).append((s.speed_cmd_rpm, s.tob_mean_Nm))
    return {w: sorted(v) for w, v in sorted(curves.items())}


def test_curves_show_the_seeds_features(quick: dict[str, Any]) -> None:
    curves = _curves(quick["results_json"])
    wobs = list(curves)
    assert len(wobs) == 9
    tob = np.array([[v for _, v in curves[w]] for w in wobs])  # rows: WOB, cols: speed
    # TOB grows with WOB at every speed
    assert np.all(np.diff(tob, axis=0) > 0), tob
    for w, row in zip(wobs, tob):
        if w < THRESHOLD_N:  # flat below 1.10 kN
            assert (row.max() - row.min()) / row.mean() < 0.05, (w, row)
        elif w > THRESHOLD_N + 150.0:  # falls then rises with speed
            k = int(np.argmin(row))
            assert 0 < k < len(row) - 1, (w, row)
            assert row[0] - row[k] > 0.03 * row[k] and row[-1] - row[k] > 0.03 * row[k]


def test_plot_has_one_curve_per_wob(quick: dict[str, Any]) -> None:
    from rig.run.results import tob_curves

    _, steps = read_results_json(quick["results_json"])
    curves = tob_curves(steps)
    assert len(curves) == 9 and all(len(c.speed_rpm) == 5 for c in curves)
    assert all(math.isfinite(x) for c in curves for x in c.tob_std_Nm)


def test_the_sample_buffers_keep_arrival_order_with_batches_queued() -> None:
    """The runner's buffers queue batches (columns, or a decoder's matrix with its rows) and
    join them when read: any mix of single samples, batches (scaled as the encoders' RPM,
    or otherwise), reads and clears gives exactly the rows
    that the same samples one at a time give, and those of a plain list of tuples (values,
    order, the scaled product, the newest sample, the tail from a time with ties); columns
    read earlier never change afterwards (read-only views of rows never written again)."""
    import random

    import numpy as np

    from rig.run.tob_data import _Series

    rng = random.Random(3)
    # (rows, matrix height): the same rows object in matrices of two heights as well
    shared = (2, 0, 3)
    layouts = [(shared, 4), (shared, 6), ((5, 1, 0), 7), ((0, 1, 2), 3)]
    for _ in range(150):
        queued, single = _Series(), _Series()
        reference: list[tuple[float, float, float]] = []
        kept: list[tuple[np.ndarray, list[float]]] = []
        k = 0.0
        for _ in range(rng.randint(1, 60)):
            pick = rng.random()
            scale = rng.choice([1.0, 60.0 / (2.0 * math.pi), -0.5])
            if pick < 0.25:
                t, a, b = k, rng.uniform(-50, 50), rng.uniform(-1, 1)
                queued.append(t, a * scale, b)
                single.append(t, a * scale, b)
                reference.append((t, a * scale, b))
                k += rng.choice([0.0, 1.0])  # ties as well
            elif pick < 0.8:
                n = rng.choice([1, 2, 9, 300, 1200])  # across the 256-row search steps
                t = k + np.floor(np.arange(n) / rng.choice([1, 3]))
                a, b = np.array([rng.uniform(-50, 50) for _ in range(n)]), np.random.rand(n)
                if rng.random() < 0.3:
                    queued.add_batch(t, a, b, scale)
                else:  # a decoder's matrix: the rows of t, a, b among others
                    rows, height = rng.choice(layouts)
                    matrix = np.random.rand(height, n)
                    matrix[rows[0]], matrix[rows[1]], matrix[rows[2]] = t, a, b
                    queued.add_rows(matrix, rows, scale)
                for i in range(n):
                    single.append(float(t[i]), float(a[i]) * scale, float(b[i]))
                    reference.append((float(t[i]), float(a[i]) * scale, float(b[i])))
                k = float(t[-1]) + 1.0
            elif pick < 0.95:  # a read in between
                since = (rng.choice(reference)[0] if reference and rng.random() < 0.7
                         else rng.uniform(-1, k + 1))  # a sample's own time: ties
                want = [r for r in reference if r[0] >= since]
                for x, y, c in zip(queued.tail(since), single.tail(since),
                                   zip(*want) if want else ((), (), ())):
                    np.testing.assert_array_equal(x, y)
                    assert x.tolist() == list(c)
                got = queued.arrays()[1]
                kept.append((got, got.tolist()))
            else:
                queued.clear()
                single.clear()
                reference.clear()
            if rng.random() < 0.2:  # the newest sample, as the averaging loop reads it
                newest = reference[-1] if reference else None
                assert queued.last() == single.last() == newest
        assert len(queued) == len(single) == len(reference)
        for x, y, c in zip(queued.arrays(), single.arrays(),
                           zip(*reference) if reference else ((), (), ())):
            np.testing.assert_array_equal(x, y)
            assert x.tolist() == list(c)
            assert not x.flags.writeable
        for view, values in kept:
            assert view.tolist() == values


def test_the_plot_thread_hands_its_error_to_the_caller() -> None:
    """run_tob draws the plot on a thread while the recorder closes: its failure is raised
    where the plot used to be drawn (after the results files), and waited for either way."""
    import threading

    from rig.commands.run import _in_background

    done = threading.Event()

    def fails() -> None:
        done.wait(5)
        raise OSError("disk full")

    wait = _in_background(fails)
    done.set()
    with pytest.raises(OSError, match="disk full"):
        wait()
    wait_quiet = _in_background(fails)
    wait_quiet(raise_error=False)  # joined, nothing raised: the first error is the caller's
    ran: list[int] = []
    _in_background(lambda: ran.append(1))()
    assert ran == [1]
