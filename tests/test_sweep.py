"""``rig sweep``: classification against points of known regime, one executor code path (local
pool, Dask LocalCluster, a real Dask scheduler with two workers), resume after a kill, the
store rules, the plot, and one-line errors.

Grids are tiny (3 x 3 points, T = 200) and at most two workers run: the machine is shared.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from rig.cli import main as rig_main
from rig.config.model import load_model
from rig.sweep.classify import REGIMES, classify
from rig.sweep.errors import SweepUsageError
from rig.sweep.execute import block_size
from rig.sweep.grid import Axis, Grid, parse_axis
from rig.sweep.task import SweepSettings, run_point
from sim.model.params import ModelParams

pytest.importorskip("pyarrow", reason="rig sweep's store needs pyarrow (the sweep extra)")

SMOOTH = (7.336, 0.6417)  # seed point 1: linearly stable
GROWING = (9.170, 1.401)  # seed point 2: weakly unstable
VIOLENT = (2.934, 1.099)  # seed point 3: strongly unstable
FAR_STABLE = (10.0, 0.1)  # deep inside the stable region of the linear chart
GRID = ["--omega0", "2:10:3", "--v", "0.4:1.4:3", "--duration", "200"]
ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def model() -> ModelParams:
    return load_model().dimensionless()


def _sweep_json(capsys: pytest.CaptureFixture[str], *argv: str) -> dict[str, Any]:
    capsys.readouterr()
    assert rig_main(["sweep", *argv, "--json"]) == 0
    return json.loads(capsys.readouterr().out)


def _table(store: Path) -> Any:
    from rig.sweep.store import SweepStore

    return SweepStore.open(store).read()


# ------------------------------------------------------------------- classification
def _point(model: ModelParams, w: float, v: float, duration: float = 300.0,
           dt: float = 0.005) -> dict[str, Any]:
    settings = SweepSettings(Grid(Axis(w, w, 1), Axis(v, v, 1)), model, duration, dt)
    return run_point(settings, 0)


@pytest.mark.parametrize("point", [SMOOTH, FAR_STABLE])
def test_linearly_stable_points_decay_at_the_linear_rate(model: ModelParams,
                                                         point: tuple[float, float]) -> None:
    row = _point(model, *point)
    assert row["linear_stable"] and row["regime"] == "decays"
    assert row["stick_fraction"] == 0 and row["bounce_fraction"] == 0
    # after the transient only the rightmost root is left: its real part is the decay rate
    assert row["growth_rate"] == pytest.approx(row["linear_abscissa"], rel=0.05)
    assert row["max_speed_ratio"] < 1.01


def test_seed_points_2_and_3_do_not_decay(model: ModelParams) -> None:
    growing = _point(model, *GROWING)
    assert not growing["linear_stable"]
    assert growing["regime"] == "torsional limit cycle"  # still growing at T = 300, no stick
    assert growing["growth_rate"] == pytest.approx(growing["linear_abscissa"], rel=0.05)
    violent = _point(model, *VIOLENT)
    assert violent["regime"] == "stick-slip with bit-bounce"
    assert 0.05 < violent["stick_fraction"] < 0.5 and violent["bounce_fraction"] > 0.01
    assert violent["max_speed_ratio"] > 2.0 and violent["amplitude"] > 1.0


@pytest.mark.parametrize("point", [SMOOTH, GROWING, VIOLENT])
def test_the_regime_does_not_change_when_dt_halves(model: ModelParams,
                                                   point: tuple[float, float]) -> None:
    assert _point(model, *point, dt=0.005)["regime"] == _point(model, *point, dt=0.0025)["regime"]


def test_classify_discards_the_transient() -> None:
    """Stick only in the first half: not stick-slip; a constant amplitude: a limit cycle."""
    tau = np.linspace(0.0, 100.0, 10001)
    stick = tau < 40.0
    result = type("R", (), {"tau": tau, "omega0": 2.0, "stick": stick,
                            "bounce": np.zeros_like(stick),
                            "phid": 2.0 * (1.0 + 0.3 * np.sin(tau))})()
    verdict = classify(result, transient=0.5)
    assert verdict.regime == "torsional limit cycle"
    assert verdict.stick_fraction == 0.0
    assert verdict.amplitude == pytest.approx(0.3, rel=1e-3)
    assert verdict.max_speed_ratio == pytest.approx(1.3, rel=1e-3)
    assert classify(result, transient=0.0).regime == "stick-slip"
    assert set(REGIMES) == {"decays", "torsional limit cycle", "stick-slip", "bit-bounce",
                            "stick-slip with bit-bounce"}


def test_parse_axis_and_block_size() -> None:
    assert parse_axis("1:2:3", "--v").values.tolist() == [1.0, 1.5, 2.0]
    assert parse_axis("0.5", "--v").values.tolist() == [0.5]
    for bad in ("1:2", "1:2:0", "2:1:3", "1:1:3", "a:b:c", "1:2:x", "nan:1:2"):
        with pytest.raises(SweepUsageError, match=r"--v: expected LO:HI:N with N >= 1"):
            parse_axis(bad, "--v")
    with pytest.raises(SweepUsageError):
        parse_axis("0:2:3", "--omega0", minimum=0.0, strict_minimum=True)
    assert block_size(9, 2, 40_000) == 2  # about 4 tasks per worker
    assert block_size(10_000, 2, 400_000) == 150  # capped at a minute of compute
    assert block_size(10_000, 2, 400_000, requested=7) == 7


# ------------------------------------------------------------ one code path, same store
@pytest.fixture(scope="module")
def pool_store(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict[str, Any]]:
    """The tiny grid on the local process pool (2 workers), the reference store."""
    store = tmp_path_factory.mktemp("sweep") / "pool"
    argv = ["sweep", *GRID, "--workers", "2", "--out", str(store), "--json"]
    import contextlib
    import io

    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        assert rig_main(argv) == 0
    return store, json.loads(out.getvalue())


def test_the_local_pool_fills_the_store(pool_store: tuple[Path, dict[str, Any]]) -> None:
    store, summary = pool_store
    assert summary["points"] == summary["computed"] == 9 and summary["skipped"] == 0
    assert summary["executor"] == "process pool" and summary["workers"] == 2
    assert summary["blocks"] == 5 and summary["block_points"] == 2
    assert sum(summary["regimes"].values()) == 9
    table = _table(store)
    assert table.column("index").to_pylist() == list(range(9))
    assert len(list(store.glob("part-*.parquet"))) == 5
    regimes = dict(zip(zip(table.column("j_omega0").to_pylist(), table.column("i_v").to_pylist()),
                       table.column("regime").to_pylist()))
    assert regimes[(0, 1)] == "stick-slip with bit-bounce"  # (2, 0.9): near seed point 3
    assert regimes[(1, 0)] == "decays"  # (6, 0.4): linearly stable


def test_dask_local_cluster_gives_the_same_store(
        pool_store: tuple[Path, dict[str, Any]], tmp_path: Path,
        capsys: pytest.CaptureFixture[str]) -> None:
    pytest.importorskip("distributed", reason="--scheduler needs dask.distributed")
    reference, _ = pool_store
    summary = _sweep_json(capsys, *GRID, "--scheduler", "local:2", "--out", str(tmp_path / "s"))
    assert summary["executor"] == "dask local:2" and summary["computed"] == 9
    assert _table(tmp_path / "s").equals(_table(reference))


@pytest.fixture
def dask_cluster(tmp_path: Path) -> Iterator[str]:
    """``dask scheduler`` and two ``dask worker`` processes on 127.0.0.1 (started here)."""
    distributed = pytest.importorskip("distributed", reason="needs dask.distributed")
    scratch = tmp_path / "dask"
    scratch.mkdir()
    info = scratch / "scheduler.json"
    dask = [sys.executable, "-m", "dask"]
    procs = [subprocess.Popen([*dask, "scheduler", "--host", "127.0.0.1", "--port", "0",
                               "--no-dashboard", "--scheduler-file", str(info)],
                              cwd=scratch, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)]
    try:
        deadline = time.monotonic() + 60
        while not (info.exists() and info.stat().st_size) and time.monotonic() < deadline:
            time.sleep(0.1)
        address = json.loads(info.read_text())["address"]
        assert address.startswith("tcp://127.0.0.1:")
        for k in range(2):
            procs.append(subprocess.Popen(
                [*dask, "worker", address, "--nthreads", "1", "--no-nanny", "--no-dashboard",
                 "--name", f"w{k}", "--local-directory", str(scratch)],
                cwd=scratch, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
        with distributed.Client(address, timeout=30) as client:
            client.wait_for_workers(2, timeout=60)
        yield address
        with distributed.Client(address, timeout=30) as client:
            client.shutdown()  # the scheduler and its workers close themselves
    finally:
        for proc in procs:
            try:
                proc.wait(timeout=15)
            except subprocess.TimeoutExpired:
                proc.terminate()
                try:
                    proc.wait(timeout=5)
                except subprocess.TimeoutExpired:
                    proc.kill()
                    proc.wait()


def test_a_dask_scheduler_with_two_workers_gives_the_same_store_and_chart(
        dask_cluster: str, pool_store: tuple[Path, dict[str, Any]], tmp_path: Path,
        capsys: pytest.CaptureFixture[str]) -> None:
    reference, _ = pool_store
    summary = _sweep_json(capsys, *GRID, "--scheduler", dask_cluster, "--out", str(tmp_path / "s"))
    assert summary["executor"] == f"dask {dask_cluster}" and summary["workers"] == 2
    assert summary["computed"] == 9 and summary["blocks"] == 5
    assert _table(tmp_path / "s").equals(_table(reference))
    # rig stability chart: the same flag, the same executor code, the same chart
    chart = ["stability", "chart", "--omega0", "1:12:6", "--v", "0:2:6", "--json"]
    capsys.readouterr()
    assert rig_main([*chart, "--scheduler", dask_cluster]) == 0
    on_dask = json.loads(capsys.readouterr().out)
    assert rig_main([*chart, "--workers", "2"]) == 0
    assert json.loads(capsys.readouterr().out)["abscissa"] == on_dask["abscissa"]


# ------------------------------------------------------------------ kill and resume
def test_a_killed_sweep_resumes_and_computes_only_the_missing_points(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    store = tmp_path / "killed"
    grid = ["--omega0", "2:10:3", "--v", "0.4:1.4:3", "--duration", "1200"]
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    proc = subprocess.Popen([sys.executable, "-m", "rig", "sweep", *grid, "--workers", "1",
                             "--block-points", "1", "--out", str(store)], cwd=ROOT, env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                            start_new_session=True)
    try:
        deadline = time.monotonic() + 120
        while not list(store.glob("part-*.parquet")) and proc.poll() is None \
                and time.monotonic() < deadline:
            time.sleep(0.01)
        assert proc.poll() is None, proc.stderr.read().decode() if proc.stderr else ""
        os.killpg(proc.pid, signal.SIGKILL)  # the command, its forkserver and its worker
    finally:
        proc.wait(timeout=30)
        if proc.stderr:
            proc.stderr.close()
    done = _table(store).column("index").to_pylist()
    assert 1 <= len(done) < 9
    summary = _sweep_json(capsys, *grid, "--workers", "2", "--out", str(store), "--resume")
    assert summary["skipped"] == len(done) and summary["computed"] == 9 - len(done)
    table = _table(store)  # every point once (read() refuses a point stored twice)
    assert table.column("index").to_pylist() == list(range(9))
    fresh = _sweep_json(capsys, *grid, "--workers", "2", "--out", str(tmp_path / "fresh"))
    assert fresh["computed"] == 9
    assert table.equals(_table(tmp_path / "fresh"))
    # resumed again: nothing left to compute
    assert _sweep_json(capsys, *grid, "--workers", "1", "--out", str(store),
                       "--resume")["computed"] == 0


# ------------------------------------------------------------------ store rules, plot
def _error(capsys: pytest.CaptureFixture[str], *argv: str) -> str:
    capsys.readouterr()
    assert rig_main(list(argv)) == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1, err
    return err.strip()


def test_an_existing_store_is_kept_without_force(
        pool_store: tuple[Path, dict[str, Any]], tmp_path: Path,
        capsys: pytest.CaptureFixture[str]) -> None:
    reference, _ = pool_store
    err = _error(capsys, "sweep", *GRID, "--workers", "1", "--out", str(reference))
    assert err.startswith("rig sweep: error: ") and "--force" in err
    other = ["--omega0", "2:10:3", "--v", "0.4:1.4:3", "--duration", "250"]
    err = _error(capsys, "sweep", *other, "--out", str(reference), "--resume")
    assert "other settings (duration)" in err
    notes = tmp_path / "notes"
    notes.mkdir()
    (notes / "keep.txt").write_text("mine")
    err = _error(capsys, "sweep", *GRID, "--out", str(notes), "--force")
    assert "not a sweep store" in err and (notes / "keep.txt").exists()
    copy = tmp_path / "copy"
    copy.mkdir()
    for f in reference.iterdir():
        (copy / f.name).write_bytes(f.read_bytes())
    summary = _sweep_json(capsys, "--omega0", "6", "--v", "0.4", "--duration", "200",
                          "--workers", "1", "--out", str(copy), "--force")
    assert summary["points"] == summary["computed"] == 1
    assert len(list(copy.glob("part-*"))) == 1


def test_the_plot_is_written_and_not_blank(pool_store: tuple[Path, dict[str, Any]],
                                           tmp_path: Path,
                                           capsys: pytest.CaptureFixture[str]) -> None:
    import matplotlib.image

    reference, _ = pool_store
    out = tmp_path / "map.png"
    assert rig_main(["sweep", "plot", str(reference), "--out", str(out)]) == 0
    image = matplotlib.image.imread(out)
    assert image.shape[0] > 400 and image.shape[1] > 800
    rgb = image[..., :3].reshape(-1, 3)
    assert len(np.unique(np.round(rgb, 2), axis=0)) > 50 and rgb.std() > 0.05
    err = _error(capsys, "sweep", "plot", str(reference), "--out", str(out))
    assert "--force" in err


@pytest.mark.parametrize(("argv", "message"), [
    (["--omega0", "1:2:0", "--v", "0:1:3", "--out", "S"],
     "rig sweep: error: --omega0: expected LO:HI:N with N >= 1, LO > 0, found '1:2:0'"),
    (["--omega0", "0:2:3", "--v", "0:1:3", "--out", "S"], "--omega0: expected LO:HI:N"),
    (["--omega0", "1:2:3", "--v", "0:1", "--out", "S"], "--v: expected LO:HI:N with N >= 1"),
    (["--v", "0:1:3", "--out", "S"], "--omega0: expected LO:HI:N with N >= 1, LO > 0, found "
     "'nothing (the flag is required)'"),
    (["--omega0", "1:2:3", "--v", "0:1:3"], "--out: expected a store folder"),
    (["--omega0", "1:2:3", "--v", "0:1:3", "--out", "S", "--workers", "0"],
     "--workers: expected an integer >= 1, found '0'"),
    (["--omega0", "1:2:3", "--v", "0:1:3", "--out", "S", "--scheduler", "nowhere"],
     "--scheduler: expected tcp://HOST:PORT"),
    (["--omega0", "1:2:3", "--v", "0:1:3", "--out", "S", "--scheduler", "local:0"],
     "--scheduler: expected tcp://HOST:PORT"),
    (["--omega0", "1:2:3", "--v", "0:1:3", "--out", "S", "--workers", "2", "--scheduler",
      "local:2"], "either --workers or --scheduler, not both"),
    (["--omega0", "1:2:3", "--v", "0:1:3", "--out", "S", "--duration", "-5"],
     "--duration: expected a time > 0, found '-5'"),
    (["--omega0", "1:2:3", "--v", "0:1:3", "--out", "S", "--dt", "10"],
     "--dt: expected a step in (0, 0.05]"),
    (["--omega0", "1:2:3", "--v", "0:1:3", "--out", "S", "--blades-deg", "90,90"],
     "blade"),
    (["--omega0", "1:2:3", "--v", "0:1:3", "--out", "S", "--block-points", "0.5"],
     "--block-points: expected an integer >= 1"),
    (["--omega0", "1:2:3", "--v", "0:1:3", "--out", "S", "--second-perturb", "-1"],
     "--second-perturb: expected a number > -1, other than --perturb, found '-1'"),
    (["--omega0", "1:2:3", "--v", "0:1:3", "--out", "S", "--second-perturb", "0.01"],
     "--second-perturb: expected a number > -1, other than --perturb"),
    (["plot", "no/such/store", "--out", "m.png"], "not a sweep store"),
    (["plot", "no/such/store"], "--out: expected a PNG path"),
])
def test_bad_flags_exit_2_with_one_line(argv: list[str], message: str, tmp_path: Path,
                                        capsys: pytest.CaptureFixture[str],
                                        monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)
    err = _error(capsys, "sweep", *argv)
    assert err.startswith("rig sweep: error: ") and message in err, err
    assert not (tmp_path / "S").exists()


def test_an_unreachable_scheduler_is_one_line(tmp_path: Path,
                                              capsys: pytest.CaptureFixture[str]) -> None:
    pytest.importorskip("distributed", reason="needs dask.distributed")
    import socket

    with socket.socket() as s:  # a port nobody listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    import rig.sweep.execute as execute

    old = execute.CONNECT_TIMEOUT_S
    execute.CONNECT_TIMEOUT_S = 2.0
    try:
        err = _error(capsys, "sweep", "--omega0", "6", "--v", "0.4", "--duration", "200",
                     "--scheduler", f"tcp://127.0.0.1:{port}", "--out", str(tmp_path / "s"))
    finally:
        execute.CONNECT_TIMEOUT_S = old
    assert "cannot reach the Dask scheduler" in err


def test_a_slow_decay_near_the_boundary_is_decay_and_a_slow_growth_is_not(
        model: ModelParams) -> None:
    """Either side of the D-subdivision curve near v = 0.77 (abscissa -4.2e-4 at omega0 = 11,
    +3.1e-4 at 12): a decay and a growth far too slow for the default decay rate."""
    below, above = _point(model, 11.0, 0.767, 600.0), _point(model, 12.0, 0.767, 600.0)
    assert below["linear_stable"] and below["regime"] == "decays"
    assert not above["linear_stable"] and above["regime"] == "torsional limit cycle"
    assert below["growth_rate"] == pytest.approx(below["linear_abscissa"], rel=0.1)
    assert above["growth_rate"] == pytest.approx(above["linear_abscissa"], rel=0.1)


# ------------------------------------------------------------------- a second start
NEAR_BOUNDARY = (7.0, 1.0)  # linearly stable (abscissa -9.8e-4), close to the boundary


def test_a_slow_transient_from_a_large_kick_is_not_a_second_attractor(model: ModelParams
                                                                      ) -> None:
    """From the bit nearly at rest the run is still a large, slowly shrinking oscillation at
    T = 1000 (classified a limit cycle): unsettled, so not counted as coexisting, although its
    regime differs from the small kick's decay."""
    w, v = NEAR_BOUNDARY
    settings = SweepSettings(Grid(Axis(w, w, 1), Axis(v, v, 1)), model, 1000.0, 0.005,
                             second_perturb=-0.9)
    row = run_point(settings, 0)
    assert row["linear_stable"] and row["regime"] == "decays" and row["settled"]
    assert row["second_regime"] != "decays" and not row["second_settled"]
    assert not row["coexisting"]
    assert set(settings.columns) == set(row)


def test_a_sweep_with_a_second_start_stores_and_plots_both(tmp_path: Path,
                                                          capsys: pytest.CaptureFixture[str]
                                                          ) -> None:
    import matplotlib.image

    store = tmp_path / "two"
    report = _sweep_json(capsys, *GRID, "--second-perturb", "-0.9", "--workers", "1",
                         "--out", str(store))
    table = _table(store)
    assert table.num_rows == 9
    coexisting = np.asarray(table.column("coexisting").to_pylist())
    settled = np.asarray(table.column("settled").to_pylist())
    second_settled = np.asarray(table.column("second_settled").to_pylist())
    same = (np.asarray(table.column("regime_code").to_pylist())
            == np.asarray(table.column("second_regime_code").to_pylist()))
    # coexisting exactly where both runs settled on different regimes
    assert np.array_equal(coexisting, settled & second_settled & ~same)
    assert report["coexisting"] == int(coexisting.sum())
    assert report["unsettled"] == int((~settled).sum())
    # the first start's columns are those of a sweep without the second start
    plain = tmp_path / "one"
    _sweep_json(capsys, *GRID, "--workers", "1", "--out", str(plain))
    one = _table(plain)
    assert "coexisting" not in one.column_names
    for name in one.column_names:
        assert one.column(name).to_pylist() == table.column(name).to_pylist(), name
    # a store made without it is not resumed with it (other settings)
    err = _error(capsys, "sweep", *GRID, "--second-perturb", "-0.9", "--out", str(plain),
                 "--resume")
    assert "other settings (second_perturb)" in err
    out = tmp_path / "map.png"
    assert rig_main(["sweep", "plot", str(store), "--out", str(out)]) == 0
    assert matplotlib.image.imread(out).shape[1] > 800
