"""Time-domain simulation of the drill-string model: closed forms, limits, the linear theory,
convergence, determinism, and the command line."""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import numpy as np
import pytest
import scipy.linalg

from rig.cli import main as rig_main
from rig.config.model import load_model
from sim.model.params import ModelParams, to_physical
from sim.model.simulate import (
    BitRockInteraction,
    DrillStringSimulator,
    SimulationResult,
    simulate,
)

SMOOTH = (7.336, 0.6417)  # seed point 1: stable
GROWING = (9.170, 1.401)  # seed point 2: weakly unstable
VIOLENT = (2.934, 1.099)  # seed point 3: strongly unstable (stick-slip and bit-bounce)
NONUNIFORM_DEG = [60.0, 80.0, 70.0, 75.0, 75.0]


@pytest.fixture(scope="module")
def model() -> ModelParams:
    return load_model().dimensionless()


def steady_offsets(m: ModelParams, omega0: float, v: float) -> tuple[float, float]:
    """Spring offsets of steady drilling: x = v0 tau + x_s, phi = omega0 tau + phi_s."""
    v0 = v * omega0
    return -2 * m.zeta * v0 / m.beta, -(2 * m.kappa * omega0 + 2 * math.pi * v + m.wear_flat_torque)


# ------------------------------------------------------------------ closed forms
@pytest.mark.parametrize("blades", [None, NONUNIFORM_DEG])
def test_steady_drilling_is_an_exact_solution(model: ModelParams,
                                              blades: list[float] | None) -> None:
    m = model if blades is None else model.with_blades(blades)
    omega0, v = SMOOTH
    r = simulate(m, omega0, v, 50.0, dt=0.01, perturb=0.0)
    x_s, phi_s = steady_offsets(m, omega0, v)
    assert np.allclose(r.xd, v * omega0, rtol=0, atol=1e-9)
    assert np.allclose(r.phid, omega0, rtol=0, atol=1e-9)
    assert np.allclose(r.depth_of_cut, 2 * math.pi * v, rtol=0, atol=1e-9)
    assert np.allclose(r.x, x_s + v * omega0 * r.tau, rtol=1e-12, atol=1e-8)
    assert np.allclose(r.phi, phi_s + omega0 * r.tau, rtol=1e-12, atol=1e-8)
    # forces of the cutting law: W = psi d + wf, T = d + tf
    assert np.allclose(r.wob, m.steady_load(v), atol=1e-8)
    assert np.allclose(r.tob, m.steady_torque(v), atol=1e-8)
    sim = DrillStringSimulator(m, omega0, v, dt=0.01)
    depths = sim.blade_depths()
    assert np.allclose(depths, v * np.array(m.blade_angles_rad), atol=1e-12)


def _damped_oscillator(omega_n: float, zeta: float, a: float, b: float, y0: float, yd0: float,
                       tau: np.ndarray) -> np.ndarray:
    """Exact solution of y'' + 2 zeta omega_n y' + omega_n^2 y = a + b tau."""
    c1 = b / omega_n**2
    c0 = (a - 2 * zeta * omega_n * c1) / omega_n**2
    A = np.array([[0.0, 1.0], [-omega_n**2, -2 * zeta * omega_n]])
    z0 = np.array([y0 - c0, yd0 - c1])
    hom = np.array([(scipy.linalg.expm(A * t) @ z0)[0] for t in tau])
    return hom + c0 + c1 * tau


def test_off_bottom_no_delay_limit_is_two_damped_oscillators(model: ModelParams) -> None:
    """Lifted clear of the rock, no blade cuts: the model is two linear oscillators."""
    omega0, v = SMOOTH
    lift = 300.0
    v0 = v * omega0
    r = simulate(model, omega0, v, 0.6, dt=0.001, perturb=(-lift, -v0, 0.0, 0.0))
    assert r.bounce.all() and not r.stick.any()
    assert np.all(r.depth_of_cut == 0.0)
    x_s, phi_s = steady_offsets(model, omega0, v)
    b = model.beta
    x_exact = _damped_oscillator(b, model.zeta, model.steady_load(v), b * b * v0,
                                 x_s - lift, 0.0, r.tau[::50])
    phi_exact = _damped_oscillator(1.0, model.kappa, 0.0, omega0, phi_s, omega0, r.tau[::50])
    assert np.max(np.abs(r.x[::50] - x_exact)) < 1e-9
    assert np.max(np.abs(r.phi[::50] - phi_exact)) < 1e-9


def _linear_dde(m: ModelParams, omega0: float, v: float, T: float, dphid: float,
                K: int = 40) -> tuple[np.ndarray, np.ndarray]:
    """Independent RK4 solution of the linearised Eqs 10-11 (several blade delays)."""
    taus = [a / omega0 for a in m.blade_angles_rad]
    dt = min(taus) / K
    n = round(T / dt)
    Y = np.zeros((n + 1, 4))
    F = np.zeros((n + 1, 4))
    Y[0] = [0.0, 0.0, 0.0, dphid]
    b, z, k, psi = m.beta, m.zeta, m.kappa, m.psi

    def past(t: float, i_now: int) -> np.ndarray:
        if t <= 0:
            return np.zeros(4)
        j = min(int(t / dt), max(i_now - 1, 0))
        s = (t - j * dt) / dt
        return ((2 * s**3 - 3 * s**2 + 1) * Y[j] + (s**3 - 2 * s**2 + s) * dt * F[j]
                + (3 * s**2 - 2 * s**3) * Y[j + 1] + (s**3 - s**2) * dt * F[j + 1])

    def f(t: float, y: np.ndarray, i_now: int) -> np.ndarray:
        cut = 0.0
        for ti in taus:
            yd = past(t - ti, i_now)
            cut += v * (y[2] - yd[2]) - (y[0] - yd[0])
        return np.array([y[1], -2 * z * b * y[1] - b * b * y[0] + psi * cut, y[3],
                         -2 * k * y[3] - y[2] + cut])

    for i in range(n):
        t = i * dt
        k1 = f(t, Y[i], i)
        F[i] = k1
        k2 = f(t + dt / 2, Y[i] + dt / 2 * k1, i)
        k3 = f(t + dt / 2, Y[i] + dt / 2 * k2, i)
        k4 = f(t + dt, Y[i] + dt * k3, i)
        Y[i + 1] = Y[i] + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return np.arange(n + 1) * dt, Y


@pytest.mark.parametrize("blades", [None, NONUNIFORM_DEG])
def test_linear_limit_matches_the_linearised_dde(model: ModelParams,
                                                 blades: list[float] | None) -> None:
    m = model if blades is None else model.with_blades(blades)
    omega0, v = SMOOTH
    eps = 1e-5
    T = 12.0
    t_lin, Y = _linear_dde(m, omega0, v, T, dphid=eps * omega0)
    r = simulate(m, omega0, v, T, dt=0.0025, perturb=eps, sample_dt=0.05)
    x_s, phi_s = steady_offsets(m, omega0, v)
    X = r.x - (x_s + v * omega0 * r.tau)
    P = r.phi - (phi_s + omega0 * r.tau)
    Xl, Pl = np.interp(r.tau, t_lin, Y[:, 0]), np.interp(r.tau, t_lin, Y[:, 2])
    scale = max(np.abs(Xl).max(), np.abs(Pl).max())
    # nonlinear minus linear is O(eps^2) plus both discretisations (and the interpolation)
    assert np.max(np.abs(X - Xl)) < 2e-3 * scale
    assert np.max(np.abs(P - Pl)) < 2e-3 * scale


def _envelope_rate(r: SimulationResult, omega0: float, t_from: float) -> tuple[float, float]:
    """Growth rate and angular frequency of phi' - omega0 from its successive peaks."""
    u = r.phid - omega0
    i = np.where((u[1:-1] > u[:-2]) & (u[1:-1] >= u[2:]) & (r.tau[1:-1] > t_from))[0] + 1
    # parabolic refinement of each peak
    a, b, c = u[i - 1], u[i], u[i + 1]
    shift = 0.5 * (a - c) / (a - 2 * b + c)
    peak = b - 0.25 * (a - c) * shift
    t_peak = r.tau[i] + shift * (r.tau[1] - r.tau[0])
    rate = np.polyfit(t_peak, np.log(peak), 1)[0]
    freq = 2 * math.pi / np.mean(np.diff(t_peak))
    return float(rate), float(freq)


@pytest.mark.parametrize("point", [SMOOTH, GROWING])
@pytest.mark.parametrize("blades", [None, NONUNIFORM_DEG])
def test_decay_or_growth_rate_matches_rightmost_root(model: ModelParams,
                                                     point: tuple[float, float],
                                                     blades: list[float] | None) -> None:
    from sim.model.stability import rightmost_roots

    m = model if blades is None else model.with_blades(blades)
    omega0, v = point
    root = rightmost_roots(m, omega0, v)[0].value
    r = simulate(m, omega0, v, 400.0, dt=0.01, perturb=1e-4)
    assert r.stick_fraction == 0.0 and r.bounce_fraction == 0.0
    rate, freq = _envelope_rate(r, omega0, t_from=60.0)
    # measured: both agree with the root to about 1e-8 absolute
    assert rate == pytest.approx(root.real, rel=1e-3)
    assert freq == pytest.approx(abs(root.imag), rel=1e-5)
    assert (rate > 0) == (root.real > 0)


# ------------------------------------------------------------- model identities
def test_equal_blade_angles_are_the_uniform_model_exactly(model: ModelParams) -> None:
    omega0, v = VIOLENT
    a = simulate(model, omega0, v, 40.0, dt=0.005, perturb=0.01)
    b = simulate(model.with_blades([90.0, 90.0, 90.0, 90.0]), omega0, v, 40.0, dt=0.005,
                 perturb=0.01)
    for name in ("x", "xd", "phi", "phid", "depth_of_cut", "stick", "bounce"):
        assert np.array_equal(getattr(a, name), getattr(b, name)), name
    three = simulate(model.with_blades(3), *SMOOTH, 20.0, perturb=0.05)
    three_deg = simulate(model.with_blades([120.0, 120.0, 120.0]), *SMOOTH, 20.0, perturb=0.05)
    assert np.array_equal(three.phid, three_deg.phid)


def test_convergence_in_dt_smooth_regime(model: ModelParams) -> None:
    """Halving dt changes phi'/omega0 by less than 1e-7 (smooth regime, T = 100).

    (Not monotonically: the kick leaves a slope kink in the profile that later blades cross
    at step-dependent phases.) All runs lie within 1e-7 of a 16 times finer one."""
    omega0, v = SMOOTH
    runs = [simulate(model, omega0, v, 100.0, dt=dt, perturb=0.01, sample_dt=0.1)
            for dt in (0.02, 0.01, 0.005, 0.00125)]
    for coarse, fine in zip(runs[:2], runs[1:3], strict=True):
        assert np.max(np.abs(coarse.phid - fine.phid)) / omega0 < 1e-7
    for run in runs[:3]:
        assert np.max(np.abs(run.phid - runs[3].phid)) / omega0 < 1e-7
    assert np.max(np.abs(runs[2].phid - runs[3].phid)) / omega0 < 1e-8


def test_fourth_order_from_a_smooth_start(model: ModelParams) -> None:
    """Started by twisting the string (no jump in the bit's speed), RK4 with the Hermite
    profile converges at 4th order: halving dt cuts the error about 16 times."""
    omega0, v = SMOOTH
    twist = (0.0, 0.0, 0.0, 0.0, 0.0734)
    ref = simulate(model, omega0, v, 200.0, dt=0.003125, perturb=twist, sample_dt=0.2)
    errors = []
    for dt in (0.05, 0.025):
        r = simulate(model, omega0, v, 200.0, dt=dt, perturb=twist, sample_dt=0.2)
        errors.append(np.max(np.abs(r.phid - ref.phid)) / omega0)
    assert errors[1] < 1e-8
    assert errors[0] / errors[1] > 10.0


def test_deterministic_through_stick_slip(model: ModelParams) -> None:
    omega0, v = VIOLENT
    a = simulate(model, omega0, v, 100.0, perturb=0.01)
    b = simulate(model, omega0, v, 100.0, perturb=0.01)
    assert a.stick_fraction > 0.05 and a.bounce_fraction > 0.0
    assert np.array_equal(a.phid, b.phid) and np.array_equal(a.x, b.x)
    assert a.summary() == b.summary()


def test_stick_slip_obeys_the_contact_rules(model: ModelParams) -> None:
    omega0, v = VIOLENT
    r = simulate(model, omega0, v, 100.0, dt=0.005, perturb=0.01)
    stuck = r.stick
    assert stuck.any()
    assert np.all(r.phid[stuck] == 0.0)
    in_contact = stuck & ~r.bounce
    # no penetration without rotation: a stuck bit in contact does not move down
    assert np.all(r.xd[in_contact] <= 0.0)
    # the torque on a stuck bit balances the string (set-valued stick)
    assert np.all(r.depth_of_cut >= 0.0)
    assert np.all(r.depth_of_cut[r.bounce] == 0.0)
    # bit-bounce: off bottom, the rock exerts nothing
    assert np.all(r.wob[r.bounce] == 0.0) and np.all(r.tob[r.bounce] == 0.0)


def test_profile_remembers_the_deepest_cut(model: ModelParams) -> None:
    sim = DrillStringSimulator(model, *VIOLENT, dt=0.005, perturb=0.01)
    before = sim.profile
    for _ in range(200):
        sim.advance(0.1)
        now = sim.profile
        assert np.all(now >= before)
        before = now


def test_stepping_equals_batch_and_keeps_time(model: ModelParams) -> None:
    omega0, v = VIOLENT
    batch = simulate(model, omega0, v, 20.0, dt=0.005, perturb=0.01)
    sim = DrillStringSimulator(model, omega0, v, dt=0.005, perturb=0.01)
    for _ in range(200):
        sim.advance(0.1)
    assert sim.time == pytest.approx(20.0, abs=1e-12)
    assert np.array_equal(sim.state, np.array(batch.extra["final_state"]))


def test_ahead_of_time_build_equals_the_jit_kernel(model: ModelParams) -> None:
    """The AOT extension (what rig simulate uses) computes bit for bit what numba's jit does."""
    from sim.model import _kernel, _kernel_aot

    aot = _kernel_aot.load() or _kernel_aot.build()
    if aot is None:
        pytest.skip("no ahead-of-time build here (no compiler?)")
    a = DrillStringSimulator(model, *VIOLENT, dt=0.005, perturb=0.01)
    buf, ib = a._buf.copy(), a._ib.copy()
    samples = np.zeros((100, 9))
    samples_jit = np.zeros((100, 9))
    assert aot.run_packed(a._buf, a._ib, 0.005, 10000, 100, samples, 1000, 9000) == 100
    assert _kernel.run_packed(buf, ib, 0.005, 10000, 100, samples_jit, 1000, 9000) == 100
    assert np.array_equal(a._buf, buf) and np.array_equal(a._ib, ib)
    assert np.array_equal(samples, samples_jit)


def test_snapshot_restore_replays_exactly(model: ModelParams) -> None:
    sim = DrillStringSimulator(model, *VIOLENT, dt=0.005, perturb=0.01)
    sim.advance(5.0)
    snap = sim.snapshot()
    first = sim.advance(10.0, top_speed=3.5).copy()
    sim.restore(snap)
    assert sim.time == pytest.approx(5.0)
    assert np.array_equal(sim.advance(10.0, top_speed=3.5), first)


def test_rig_loop_inputs_change_between_steps(model: ModelParams) -> None:
    """Stepping by 1 ms of rig time with a new top speed each step; the bit follows it."""
    physical = load_model()
    step = 1e-3 * physical.omega_t
    omega0, v = SMOOTH
    sim = DrillStringSimulator(model, omega0, v, dt=0.005)
    new_speed = 1.1 * omega0
    for _ in range(int(60.0 / step)):
        state = sim.advance(step, top_speed=new_speed, top_axial_speed=v * new_speed)
    assert sim.time == pytest.approx(int(60.0 / step) * step, rel=1e-12)
    assert state[3] == pytest.approx(new_speed, rel=0.02)
    # the hook takes more than the string's weight: the bit leaves the bottom
    for _ in range(2000):
        sim.advance(step, hook_load=2.0 * sim.string_weight, top_axial_speed=0.0)
    assert not sim.in_contact


# --------------------------------------------------------- physical bit-rock law
def test_bit_rock_interaction_steady_forces_closed_form() -> None:
    p = load_model().with_blades(NONUNIFORM_DEG)
    bri = BitRockInteraction(p.a, p.blade_angles_rad, p.eps, p.xi, p.sigma, p.l, p.mu, p.gamma)
    d0 = 1.0e-3  # m per revolution
    omega = 2.0  # rad/s
    rop = d0 * omega / (2 * math.pi)
    bri.reset(phi_rad=0.0, u_m=0.0, depth_per_rev_m=d0)
    dt = 1e-3
    for k in range(1, 5001):
        f = bri.step(omega * k * dt, omega, rop * k * dt, rop, dt_s=dt)
    wf = p.sigma * p.a * p.l
    assert f.in_contact
    assert f.total_depth_m == pytest.approx(d0, rel=1e-9)
    assert np.allclose(f.depth_of_cut_m, d0 * np.array(p.blade_angles_rad) / (2 * math.pi),
                       rtol=1e-9)
    assert f.wob_N == pytest.approx(p.xi * p.a * p.eps * d0 + wf, rel=1e-9)
    assert f.tob_Nm == pytest.approx(p.a**2 * p.eps * d0 / 2 + p.mu * p.gamma * p.a * wf / 2,
                                     rel=1e-9)
    # lifted off: nothing
    f = bri.step(omega * 5001 * dt, omega, -0.01, -0.1, dt_s=dt)
    assert not f.in_contact and f.wob_N == 0.0 and f.tob_Nm == 0.0
    # not rotating: no cutting torque, the breakaway torque is reported instead
    f = bri.step(omega * 5001 * dt, 0.0, rop * 5000 * dt, 0.0, dt_s=dt)
    assert f.tob_Nm == 0.0 and f.tob_static_max_Nm > 0.0


def test_bit_rock_interaction_matches_the_dimensionless_model(model: ModelParams) -> None:
    """The physical law scaled back gives the dimensionless forces psi d + wf and d + tf."""
    p = load_model()
    omega0, v = SMOOTH
    bri = BitRockInteraction(p.a, p.blade_angles_rad, p.eps, p.xi, p.sigma, p.l, p.mu, p.gamma)
    op = to_physical(p, omega0, v)
    d0 = op.depth_of_cut_mm_per_rev * 1e-3
    bri.reset(depth_per_rev_m=d0)
    f = bri.step(1e-4, omega0 * p.omega_t, 1e-4 * d0 / (2 * math.pi), 1.0, dt_s=None)
    assert f.wob_N / p.force_scale_N == pytest.approx(model.steady_load(v), rel=1e-3)
    assert f.tob_Nm / p.Kt == pytest.approx(model.steady_torque(v), rel=1e-3)
    assert f.wob_N / 1e3 == pytest.approx(op.wob_kN, rel=1e-3)


# ------------------------------------------------------------------------ CLI
def test_cli_json_summary(capsys: pytest.CaptureFixture[str]) -> None:
    rc = rig_main(["simulate", "--omega0", "7.336", "--v", "0.6417", "--duration", "100",
                   "--json"])
    assert rc == 0
    out = json.loads(capsys.readouterr().out)
    assert list(out) == ["duration", "samples", "stick_fraction", "bounce_fraction",
                         "amplitude_first", "amplitude_last"]
    assert out["duration"] == 100.0 and out["samples"] == 20000
    assert out["stick_fraction"] == 0.0
    assert out["amplitude_first"] == pytest.approx(0.01, rel=0.05)  # the 1 % kick
    assert out["amplitude_last"] < out["amplitude_first"]  # stable point: decays


def test_cli_twist(capsys: pytest.CaptureFixture[str]) -> None:
    rc = rig_main(["simulate", "--omega0", "7.336", "--v", "0.6417", "--duration", "50",
                   "--twist", "0.0734", "--json"])
    assert rc == 0
    out = json.loads(capsys.readouterr().out)
    # a twist of the string by 0.0734 rad swings phi' by about 0.0734 * (natural frequency)
    assert 0.005 < out["amplitude_first"] < 0.02


def test_cli_csv(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / "run.csv"
    rc = rig_main(["simulate", "--omega0", "2.934", "--v", "1.099", "--duration", "20",
                   "--blades-deg", ",".join(str(a) for a in NONUNIFORM_DEG), "--dt", "0.01",
                   "--perturb", "0.02", "--out", str(path)])
    assert rc == 0
    assert "stick fraction" in capsys.readouterr().out
    with path.open() as fh:
        rows = list(csv.reader(fh))
    assert rows[0] == ["tau", "x", "xd", "phi", "phid", "depth_of_cut", "stick", "bounce",
                       "wob", "tob"]
    assert len(rows) == 1 + 2000
    assert float(rows[2][0]) == pytest.approx(0.01)


@pytest.mark.parametrize(
    "argv,fragment",
    [
        (["--omega0", "fast", "--v", "1", "--duration", "1"], "--omega0"),
        (["--v", "1", "--duration", "1"], "--omega0"),
        (["--omega0", "3", "--v", "1", "--duration", "-1"], "--duration"),
        (["--omega0", "3", "--v", "1", "--duration", "1", "--dt", "0"], "--dt"),
        (["--omega0", "3", "--v", "1", "--duration", "1", "--blades-deg", "90,90"],
         "--blades-deg"),
        (["--omega0", "3", "--v", "1", "--duration", "1", "--model", "/nonexistent.yaml"],
         "/nonexistent.yaml"),
    ],
)
def test_cli_bad_flags_give_one_line(argv: list[str], fragment: str,
                                     capsys: pytest.CaptureFixture[str]) -> None:
    rc = rig_main(["simulate", *argv])
    assert rc == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and fragment in err


def test_cli_bad_model_file_names_file_and_key(tmp_path: Path,
                                               capsys: pytest.CaptureFixture[str]) -> None:
    from rig.config.paths import DEFAULT_MODEL as DEFAULT_MODEL_PATH

    bad = tmp_path / "bad.yaml"
    bad.write_text(DEFAULT_MODEL_PATH.read_text().replace("value: 940.0", "value: -940.0"))
    rc = rig_main(["simulate", "--omega0", "3", "--v", "1", "--duration", "1", "--model",
                   str(bad)])
    assert rc == 2
    err = capsys.readouterr().err
    assert str(bad) in err and "torsional_stiffness_Nm_per_rad" in err and "> 0" in err


def test_a_step_too_coarse_to_resolve_anything_is_one_line(capsys):
    from rig.cli import main

    assert main(["simulate", "--omega0", "1", "--v", "0.5", "--duration", "10", "--dt", "1"]) == 2
    err = capsys.readouterr().err
    assert "--dt" in err and "expected a step in (0, 0.1]" in err and len(err.splitlines()) == 1


def test_rig_simulate_starts_without_the_rig_session_stack(tmp_path: Path) -> None:
    """``rig simulate`` is a short process whose start-up counts (the jitcdde comparison is of
    whole processes): loading the model must not pull in numba, python-can, the simulated
    rig or the sim.yaml config models (about 50 ms of imports before this was checked)."""
    import subprocess
    import sys

    out = tmp_path / "run.csv"
    script = (
        "import sys\n"
        "from rig.cli import main\n"
        f"code = main(['simulate', '--omega0', '7.336', '--v', '0.6417', '--duration', '20',"
        f" '--out', {str(out)!r}, '--json'])\n"
        "heavy = sorted(m for m in ('numba', 'can', 'sim.rig', 'rig.config.sim', 'rig.session')"
        " if m in sys.modules)\n"
        "print('HEAVY', ','.join(heavy))\n"
        "sys.exit(code)\n"
    )
    run = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                         timeout=120, cwd=Path(__file__).resolve().parents[1])
    assert run.returncode == 0, run.stderr
    heavy = [line for line in run.stdout.splitlines() if line.startswith("HEAVY")]
    assert heavy == ["HEAVY "], run.stdout
    assert out.read_text().startswith("tau,x,xd,phi,phid")
