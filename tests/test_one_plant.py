"""One plant (issue 14, item 4): the model of ``sim.model`` and the simulated rig integrate the
same equations of motion with the same step function (``sim.model._kernel``), in two
configurations (``sim.model.plant.PlantConfiguration``).

The equivalence test runs the paper's model twice through the kernel: in its dimensionless
form (``DrillStringSimulator``) and in SI units, configured the way the rig is configured
(masses, inertias, stiffnesses and the bit-rock law's SI coefficients, ``paper_si``), from the
same start scaled to SI. Through stick-slip and bit-bounce the two trajectories, scaled back,
must agree to rounding, switch for switch. A wrong scaling of any term of the generalised
equations (a mass or inertia not divided, a damping on the wrong speed, a force or torque
coefficient of the law) separates them within a few steps. The same run through the rig's
own substep (``sim.rig.kernel._plant_step``, which sets the inputs from the stack and the
drive before the shared step), with the motor made stiff (a prescribed top speed), must give
the model's trajectory too: an input set wrongly (an inertia off by 0.1 %) fails it.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from rig.config.model import load_model
from rig.config.sim import load_plant_config
from sim.model import _kernel_layout as k
from sim.model.params import PhysicalParams
from sim.model.plant import PlantConfiguration
from sim.model.simulate import SAMPLE_COLUMNS, DrillStringSimulator, _kernel
from sim.rig.config import PlantParams

VIOLENT = (2.934, 1.099)  # seed point 3: stick-slip and bit-bounce


@pytest.fixture(scope="module")
def phys() -> PhysicalParams:
    return load_model()


def _si_copy(sim: DrillStringSimulator, phys: PhysicalParams) -> tuple[np.ndarray, np.ndarray]:
    """The simulator's packed state in SI units, configured by ``PlantConfiguration.paper_si``."""
    L, wt, F = phys.L, phys.omega_t, phys.force_scale_N
    buf, ib = sim._buf.copy(), sim._ib.copy()
    buf[k.O_Y:k.O_Y + k.NY] *= np.array([L, L * wt, 1.0, wt, 1.0, L, wt])
    par = buf[k.O_PAR:k.O_PAR + k.NPAR]
    omega, load, v_top = par[k.P_TOP_SPEED], par[k.P_LOAD], par[k.P_TOP_V]
    par[:] = 0.0
    PlantConfiguration.paper_si(phys).fill(par)
    par[k.P_H], par[k.P_INV_H] = sim._h, 1.0 / sim._h
    par[k.P_TOP_SPEED], par[k.P_LOAD], par[k.P_TOP_V] = omega * wt, load * F, v_top * L * wt
    n, npts, ob = int(ib[0]), int(ib[1]), k.O_BLADES
    buf[ob + n:ob + 3 * n] *= L  # the blades' saved surface values and slopes
    buf[ob + 3 * n:ob + 3 * n + 2 * npts] *= L  # the profile and its slopes
    return buf, ib


def test_the_paper_model_in_si_units_reproduces_the_dimensionless_trajectory(
        phys: PhysicalParams) -> None:
    model = phys.dimensionless()
    dt, steps = 0.005, 12000  # T = 60: stick-slip and bit-bounce from a 30 % kick
    sim = DrillStringSimulator(model, *VIOLENT, dt=dt, perturb=0.3)
    si, si_ib = _si_copy(sim, phys)
    kern = _kernel()
    a = np.zeros((steps, len(SAMPLE_COLUMNS)))
    b = np.zeros_like(a)
    kern.run_packed(sim._buf, sim._ib, dt, steps, 1, a, 0, 0)
    kern.run_packed(si, si_ib, dt / phys.omega_t, steps, 1, b, 0, 0)
    L, wt = phys.L, phys.omega_t
    scale = np.array([L, L * wt, 1.0, wt, L, 1.0, 1.0, phys.force_scale_N, phys.Kt])
    b /= scale
    st_a = sim._buf[k.O_STATS:k.O_STATS + k.NSTATS]
    st_b = si[k.O_STATS:k.O_STATS + k.NSTATS]
    # the run goes through the nonsmooth regimes the test is about
    assert a[:, 5].mean() > 0.1 and a[:, 6].mean() > 0.01 and st_a[k.S_SWITCHES] > 50
    assert np.array_equal(a[:, 5], b[:, 5]) and np.array_equal(a[:, 6], b[:, 6])
    assert st_b[k.S_SWITCHES] == st_a[k.S_SWITCHES]
    for i, name in enumerate(SAMPLE_COLUMNS):
        if name in ("stick", "bounce"):
            continue
        span = float(np.abs(a[:, i]).max())
        assert np.abs(b[:, i] - a[:, i]).max() < 1e-8 * span, name
    for s in (k.S_STICK, k.S_BOUNCE):
        assert st_b[s] == pytest.approx(st_a[s], rel=1e-9)


def _rig_par(**plant_overrides: Any) -> np.ndarray:
    raw = load_plant_config()
    for key, value in plant_overrides.items():
        raw["shaft"][key] = value
    par = np.zeros(k.NPAR)
    PlantParams.from_config(raw).plant_configuration().fill(par)
    return par


def test_the_rig_is_a_configuration_of_the_same_equations() -> None:
    """The rig's configuration differs from the paper's where the rig does: no axial spring
    (dead weight), a top that is the motor (rigid: one inertia; flexible: a driven inertia
    behind the shaft's stiffness and twist damping), the named cutting-face term on."""
    rigid, flexible = _rig_par(), _rig_par(kind="flexible")
    assert rigid[k.P_KA] == 0.0 and flexible[k.P_KA] == 0.0
    assert rigid[k.P_TOP_MODE] == k.TOP_RIGID and rigid[k.P_KT] == 0.0
    assert flexible[k.P_TOP_MODE] == k.TOP_DRIVEN and flexible[k.P_KT] > 0.0
    assert flexible[k.P_CW] > 0.0 and flexible[k.P_CB] == 0.0
    assert rigid[k.P_CF] > 0.0 and rigid[k.P_CF_DMU] > 0.0
    paper = np.zeros(k.NPAR)
    PlantConfiguration.paper(load_model().dimensionless()).fill(paper)
    assert paper[k.P_CF] == 0.0 and paper[k.P_TOP_MODE] == k.TOP_PRESCRIBED


def test_the_rigs_stick_slip_keeps_the_models_invariants() -> None:
    """The flexible-shaft rig at 2.19 kN and 10 rpm, sampled every ms from the plant: the bit
    sticks exactly (speed 0) and slips, does not sink while stuck (no penetration without
    rotation), and its depth of cut stays near the steady one (a bit breaking away from
    rest sinks while it barely turns; the profile must not turn that into a spurious step)."""
    from rig.config.sim import validate_plant_config
    from rig.session.core import Session

    raw = load_plant_config()
    raw["shaft"]["kind"] = "flexible"
    raw = validate_plant_config(raw, "sim.yaml")
    session = Session("sim", plant_config=raw, seed=0)
    rows = []
    try:
        session.set_disk_stack(8)
        motor = session.motor
        motor.set_acceleration_rpm_per_s(120.0)
        motor.enable()
        motor.set_speed_rpm(10.0)
        for _ in range(8000):
            session.sleep(0.001)
            st = session.sim.plant_state()
            rows.append((st.bit_speed_rad_s, st.bit_angle_rad, st.axial_position_m,
                         st.depth_of_cut_m))
        wob = float(session.sim.wob_static_N)
        motor.stop_rotation()
        session.sleep(1.0)
        motor.disable()
    finally:
        session.close()
    speed, angle, axial, depth = np.array(rows).T
    stuck = speed == 0.0
    assert 0.1 < stuck[2000:].mean() < 0.9  # stick-slip once the shaft has wound up
    assert speed.max() > 2.0 * 10.0 * 2.0 * np.pi / 60.0
    starts = np.flatnonzero(stuck[1:] & ~stuck[:-1]) + 1
    assert len(starts) >= 2
    held = np.flatnonzero(stuck[1:] & stuck[:-1] & (angle[1:] == angle[:-1])) + 1
    assert len(held) > 1000
    assert np.array_equal(axial[held], axial[held - 1])
    steady = PlantParams.from_config(raw).steady_depth_of_cut_m(wob)
    assert depth.max() < 1.5 * steady


def test_the_rigs_plant_step_with_a_stiff_motor_reproduces_the_model(phys: PhysicalParams
                                                                      ) -> None:
    """The rig's own substep (``sim.rig.kernel._plant_step``: the inputs it sets from the
    stack and the drive, then the shared step) with the paper's parameters in SI units and the
    motor made stiff (the top turning at the prescribed speed), no heterogeneity and the
    contact damping about a zero mean rate: the model's trajectory, step for step."""
    from sim.rig import kernel as K

    model = phys.dimensionless()
    dt, steps = 0.005, 6000  # T = 30 from a 30 % kick at point 3: stick-slip and bounce
    sim = DrillStringSimulator(model, *VIOLENT, dt=dt, perturb=0.3)
    si, si_ib = _si_copy(sim, phys)
    ref = np.zeros((steps + 1, len(SAMPLE_COLUMNS)))
    _kernel().run_packed(sim._buf, sim._ib, dt, steps + 1, 1, ref, 0, 0)
    n, npts, ob = int(si_ib[0]), int(si_ib[1]), k.O_BLADES
    geo = (si[ob:ob + n], si_ib[2:2 + n], si[ob + n:ob + 2 * n], si[ob + 2 * n:ob + 3 * n],
           si[ob + 3 * n:ob + 3 * n + npts], si[ob + 3 * n + npts:ob + 3 * n + 2 * npts],
           np.zeros(n), si[k.O_Y:k.O_Y + k.NY], si[k.O_PAR:k.O_PAR + k.NPAR],
           si[k.O_MODE:k.O_MODE + k.NMODE], si[k.O_WORK:k.O_WORK + k.WORK],
           si[k.O_STATS:k.O_STATS + k.NSTATS], np.zeros((0, len(SAMPLE_COLUMNS))))
    S, Q, P = np.zeros(K.N_S), np.zeros(K.N_Q, dtype=np.int64), np.zeros(K.N_P)
    S[K.S_WDEAD] = geo[8][k.P_LOAD]
    S[K.S_MASS], S[K.S_JBHA] = phys.M, phys.I
    P[K.P_FLEX] = 1.0  # the bit's inertia is the stack's (here: the paper's I)
    P[K.P_A], P[K.P_EPS] = phys.a, phys.eps
    P[K.P_TLP], P[K.P_TLOAD] = 1e300, 1.0  # the damping's reference speed stays 0
    y, mode = geo[7], geo[9]
    L, wt = phys.L, phys.omega_t
    got = np.zeros((steps, 5))
    for i in range(steps):
        K._plant_step(S, Q, P, geo, 0.0, 0.0, dt / wt)
        got[i] = (y[0] / L, y[1] / (L * wt), y[2], y[3] / wt, mode[k.M_ROT] == k.ROT_STUCK)
    want = ref[1:]
    assert want[:, 5].mean() > 0.1 and want[:, 6].any()
    assert np.array_equal(got[:, 4], want[:, 5])
    for col, name in enumerate(("x", "xd", "phi", "phid")):
        span = float(np.abs(want[:, col]).max())
        assert np.abs(got[:, col] - want[:, col]).max() < 1e-8 * span, name
    assert S[K.S_W_B] == y[3] and S[K.S_U] == y[0]  # the rig's sensors see this state
