"""Set-valued stick and located switches (issue 14, items 1-2): the invariants of the hybrid
integrator, stick at the seed's point 2, and the stick and bounce fractions converged in dt.

Run sizes (CI budget about a minute for this file, see the per-test notes): point 2 grows
from the 1 % kick into a periodic stick-slip cycle (stick from tau ~ 540, periodic from
tau ~ 700), so its fractions are deterministic and a run of T = 1200 is enough. Point 3 is
chaotic: its fractions are time averages with a sampling error of about 0.7 % (stick) and
1.4 % (bounce) at T = 40000 (block averages, 20 blocks), so the convergence test needs that
length; shorter runs scatter by more than the 2 % the test asks for.
"""

from __future__ import annotations

import numpy as np
import pytest

from sim.model.params import ModelParams, load_model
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
    less than 2 % (measured: under 0.1 %)."""
    runs = [simulate(model, *GROWING, 1000.0, dt=dt, perturb=0.01) for dt in (0.005, 0.0025)]
    assert runs[0].stick_fraction > 0.02
    assert _rel(runs[0].stick_fraction, runs[1].stick_fraction) < 0.002
    assert runs[0].bounce_fraction == runs[1].bounce_fraction == 0.0


def test_fractions_converge_in_dt_at_point_3(model: ModelParams) -> None:
    """Chaotic: time averages over T = 40000 (sampling error ~0.7 % stick, ~1.4 % bounce).
    Halving the default step changes both by under 2 % (measured: 0.01 % and 0.8 %); the old
    scheme drifted by ~35 % in the bounce fraction between dt = 0.005 and dt -> 0."""
    runs = [simulate(model, *VIOLENT, 40000.0, dt=dt, perturb=0.01, sample_dt=10.0)
            for dt in (0.005, 0.0025)]
    assert 0.1 < runs[0].stick_fraction < 0.25 and 0.01 < runs[0].bounce_fraction < 0.05
    assert _rel(runs[0].stick_fraction, runs[1].stick_fraction) < 0.02
    assert _rel(runs[0].bounce_fraction, runs[1].bounce_fraction) < 0.02
