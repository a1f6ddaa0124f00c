"""Set-valued stick and located switches (issue 14, items 1-2): the invariants of the hybrid
integrator, stick at the seed's point 2, and the stick and bounce fractions converged in dt.

Run sizes (CI budget: under a minute for this file on a free core): point 2 grows from the
1 % kick into a periodic stick-slip cycle (stick from tau ~ 540, periodic from tau ~ 700), so
its fractions are deterministic and runs of T = 1000-1200 are enough. Point 3 is chaotic:
a long run's fractions carry a sampling error (block averages: about 0.7 % stick and 1.4 %
bounce at T = 40000, twice that at T = 10000), larger than the 2 % a single pair of runs at
dt and dt/2 is asked to meet unless T is several 1e5. So the 2 % test at point 3 compares
the two steps on the same segments of one trajectory (80 x 25 time units: the step's effect
alone, measured 0.01 %), and a T = 25000 pair checks the long-run statistics agree within
their sampling error.
"""

from __future__ import annotations

import numpy as np
import pytest

from rig.config.model import load_model
from sim.model.params import ModelParams
from sim.model.simulate import DrillStringSimulator, SimulationResult, simulate

GROWING = (9.170, 1.401)  # seed point 2: weakly unstable, periodic stick-slip when saturated
VIOLENT = (2.934, 1.099)  # seed point 3: stick-slip and bit-bounce (chaotic)


@pytest.fixture(scope="module")
def model() -> ModelParams:
    return load_model().dimensionless()


@pytest.fixture(scope="module")
def violent(model: ModelParams) -> SimulationResult:
    """Point 3 sampled at every step of the default dt (stick-slip, bounce, backward turns)."""
    return simulate(model, *VIOLENT, 600.0, dt=0.005, perturb=0.01, sample_dt=0.005)


def _string_forces(m: ModelParams, r: SimulationResult) -> tuple[np.ndarray, np.ndarray]:
    """Torque and axial force the string applies to the bit (perturb = a number: the top
    angle is omega0 tau and the top position v0 tau)."""
    v0 = r.v * r.omega0
    t_app = r.omega0 * r.tau - r.phi - 2.0 * m.kappa * r.phid
    f_app = (m.steady_load(r.v) - m.beta**2 * (r.x - v0 * r.tau)
             - 2.0 * m.zeta * m.beta * r.xd)
    return t_app, f_app


def _static_range(m: ModelParams, depth: np.ndarray, normal: np.ndarray
                  ) -> tuple[np.ndarray, np.ndarray]:
    """[-t_fr, d + t_fr], t_fr = tf * (wear-flat load) / wf, the load clipped to [0, wf]."""
    t_fr = m.wear_flat_torque * np.clip(normal, 0.0, m.wear_flat_force) / m.wear_flat_force
    return -t_fr, depth + t_fr


# ------------------------------------------------------------------ invariants
def test_a_stuck_bit_holds_the_string_torque_within_the_static_range(
        model: ModelParams, violent: SimulationResult) -> None:
    r = violent
    stuck = r.stick
    assert stuck.mean() > 0.05
    assert np.all(r.phid[stuck] == 0.0)
    t_app, _ = _string_forces(model, r)
    # the torque on a stuck bit is the string's torque (set-valued friction) ...
    assert np.max(np.abs(r.tob[stuck] - t_app[stuck])) < 1e-8
    # ... inside the static range; the rock carries the axial load (wob) of a stuck bit
    lo, hi = _static_range(model, r.depth_of_cut, r.wob)
    assert np.all(t_app[stuck] <= hi[stuck] + 1e-9)
    assert np.all(t_app[stuck] >= lo[stuck] - 1e-9)


def test_no_axial_penetration_while_stuck(model: ModelParams,
                                          violent: SimulationResult) -> None:
    r = violent
    both = r.stick[:-1] & r.stick[1:]  # consecutive samples of one stuck episode
    assert both.sum() > 1000
    assert np.all(r.phi[1:][both] == r.phi[:-1][both])  # the bit does not turn
    assert np.all(r.x[1:][both] <= r.x[:-1][both])  # nor move down into the rock
    assert np.all(r.depth_of_cut[1:][both] <= r.depth_of_cut[:-1][both])
    in_contact = r.stick & ~r.bounce
    assert np.all(r.xd[in_contact] <= 0.0)
    # and it cuts nothing: the profile is frozen while it sticks
    sim = DrillStringSimulator(model, *VIOLENT, dt=0.005, perturb=0.01)
    while not sim.stuck:
        sim.advance(0.005)
    before = sim.profile
    episode = 0
    while sim.stuck:
        sim.advance(0.005)
        episode += 1
        if sim.stuck:
            assert np.array_equal(sim.profile, before)
    assert episode > 10


def test_backward_rotation_only_past_the_static_range(model: ModelParams,
                                                      violent: SimulationResult) -> None:
    """Backward rotation starts only where the string's torque is below -t_fr: at point 3
    (where the string swings back after a slip) and with the top reversed; a top that stops
    leaves the bit stuck for good."""
    r = violent
    t_app, _ = _string_forces(model, r)
    starts = np.where((r.phid[1:] < 0.0) & (r.phid[:-1] >= 0.0))[0] + 1
    assert starts.size > 0
    # at the first backward sample the backward branch accelerates backward: string torque
    # below the friction the rock opposes (tob = -t_fr there), to within one step's change
    assert np.all(r.tob[starts] <= 0.0)
    assert np.all(t_app[starts] < r.tob[starts] + 0.005 * 4.0)

    def stuck_simulator() -> DrillStringSimulator:
        s = DrillStringSimulator(model, *VIOLENT, dt=0.005, perturb=0.01)
        while not (s.stuck and s.in_contact and s.state[1] == 0.0):
            s.advance(0.005)
        return s

    def string_torque(s: DrillStringSimulator) -> float:
        y = s._y
        return float(y[4] - y[2] - 2.0 * model.kappa * y[3])

    def lower_bound(s: DrillStringSimulator) -> float:
        y = s._y
        f_app = s.string_weight - model.beta**2 * (y[0] - y[5]) - 2 * model.zeta * model.beta * y[1]
        return float(_static_range(model, np.zeros(1), np.array([f_app]))[0][0])

    # the top stops: the string's torque stays inside the static range, the bit stays stuck
    sim = stuck_simulator()
    x0 = sim.state[0]
    for _ in range(4000):
        sim.advance(0.005, top_speed=0.0, top_axial_speed=0.0)
        assert sim.stuck and sim.state[3] == 0.0 and sim.state[0] <= x0
    # the top turns back: stuck until the torque passes -t_fr, then backward
    sim = stuck_simulator()
    margins = []
    while sim.stuck:
        margins.append(string_torque(sim) - lower_bound(sim))
        sim.advance(0.005, top_speed=-1.0)
    assert sim.state[3] < 0.0
    assert len(margins) > 20
    assert min(margins) >= -1e-9  # held while the torque was inside the range
    assert margins[-1] < 0.005 * 1.5  # and let go within the step it left it


# ------------------------------------------------------------- stick at point 2
def test_stick_found_at_point_2_and_checked_independently(model: ModelParams) -> None:
    """Point 2 saturates into periodic stick-slip; the reported stick fraction equals the
    time phi' spends near 0 (dense output, eps -> 0) and a run at a 10 times smaller step."""
    omega0, v = GROWING
    r = simulate(model, omega0, v, 1200.0, dt=0.005, perturb=0.01, sample_dt=0.005)
    window = r.tau >= 800.0
    stick = float(r.stick[window].mean())
    assert stick > 0.04
    below = [float(np.mean(np.abs(r.phid[window]) < eps * omega0))
             for eps in (1e-2, 1e-3, 1e-4, 1e-5)]
    assert below[0] > 0.07  # the 'about 8 % below 0.01 omega0'
    assert below == sorted(below, reverse=True)
    assert stick <= below[-1] <= 1.02 * stick
    fine = simulate(model, omega0, v, 1200.0, dt=0.0005, perturb=0.01, sample_dt=0.005)
    assert float(fine.stick[window].mean()) == pytest.approx(stick, rel=0.01)
    assert fine.stick_fraction == pytest.approx(r.stick_fraction, rel=0.01)


# ------------------------------------------------------------------ convergence
def _rel(a: float, b: float) -> float:
    return abs(a - b) / max(abs(a), abs(b)) if max(abs(a), abs(b)) > 0 else 0.0


def test_fractions_converge_in_dt_at_point_2(model: ModelParams) -> None:
    """Deterministic (growth, then a periodic cycle): halving dt changes the fractions by far
    less than 2 % (measured over T = 2000: 0.0337673 / 0.03376770 / 0.03376773 at dt = 0.01 /
    0.005 / 0.0025, differences falling about 16 times per halving)."""
    runs = [simulate(model, *GROWING, 1000.0, dt=dt, perturb=0.01) for dt in (0.005, 0.0025)]
    assert runs[0].stick_fraction > 0.02
    assert _rel(runs[0].stick_fraction, runs[1].stick_fraction) < 1e-4
    assert runs[0].bounce_fraction == runs[1].bounce_fraction == 0.0
    for r in runs:  # every switch located (none left to the end of a step)
        assert r.extra["switches"] > 50 and r.extra["capped_steps"] == 0


def test_fractions_converge_in_dt_at_point_3_paired(model: ModelParams) -> None:
    """Halving the default step changes both fractions by under 2 % (measured: 0.01 %).

    Point 3 is chaotic, so two long runs at different steps sample the attractor along
    different trajectories and their fractions differ by the sampling error (below). Here
    the two steps are compared on the same 80 segments of 25 time units along one
    trajectory (each segment run at dt and at dt/2 from the same state, same profile grid):
    the trajectories stay together over a segment, and the difference is the step's effect
    alone. The old scheme (capture at the end of a step) gave -3.5 % in stick and +10 % in
    bounce here (paired, 2-3 standard errors)."""
    dt = 0.005
    sim = DrillStringSimulator(model, *VIOLENT, dt=dt, perturb=0.01)
    sim.advance(200.0)  # onto the attractor
    coarse = np.zeros(2)
    fine = np.zeros(2)
    for _ in range(80):
        start = sim.snapshot()
        fine += sim.advance_with_fractions(25.0, step=dt / 2)
        sim.restore(start)
        coarse += sim.advance_with_fractions(25.0)
    assert 0.1 < coarse[0] / 80 < 0.25 and 0.01 < coarse[1] / 80 < 0.05
    assert _rel(coarse[0], fine[0]) < 0.02
    assert _rel(coarse[1], fine[1]) < 0.02


def _block_error(flags: np.ndarray, blocks: int = 20) -> float:
    """Standard error of the mean of ``flags`` from block averages."""
    means = flags[: flags.size // blocks * blocks].reshape(blocks, -1).mean(axis=1)
    return float(means.std(ddof=1) / np.sqrt(blocks))


def test_long_run_fractions_agree_within_their_sampling_error_at_point_3(
        model: ModelParams) -> None:
    """Unpaired long runs (T = 25000) at dt and dt/2: the fractions agree within three
    standard errors of their difference (block averages; at T = 25000 about 1 % in stick and
    2 % in bounce per run, so a 2 % bound on one pair would test the chaos, not the step)."""
    runs = [simulate(model, *VIOLENT, 25000.0, dt=dt, perturb=0.01, sample_dt=0.05)
            for dt in (0.005, 0.0025)]
    for name in ("stick", "bounce"):
        a, b = (getattr(r, name) for r in runs)
        err = float(np.hypot(_block_error(a), _block_error(b)))
        fa, fb = (getattr(r, f"{name}_fraction") for r in runs)
        assert abs(fa - fb) < 3.0 * err + 1e-3 * fa, name
        assert err < 0.03 * fa, name  # and the runs are long enough to mean something
