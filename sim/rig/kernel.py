"""The compiled hot path of the simulated rig: plant, sensor models and frame packing.

One call of :func:`run_chunk` advances the plant by a number of substeps (``time.substep_s``,
0.5 ms), applying the motor commands received for that interval at their timestamps, and at
every 1 ms tick packs the frames due at that tick, using the layout tables built from the DBC
(:mod:`sim.rig.codec`), straight into the columns the accelerated session hands over
(timestamp, id, dlc, payload): Python then only slices them, or wraps the bytes into
``can.Message`` objects and sends them. The state lives in plain arrays owned by
:class:`sim.rig.SimulatedRig` (indices below), so the kernel is a pure function of its
arguments and deterministic.

The plant is ``sim.model``'s (one plant): its equations of motion (``sim.model._kernel.rhs``)
and its step function (``run_steps``: RK4 with located stick, contact and wear-flat switches,
the blades cutting the bottom-hole profile) in the rig's configuration
(``PlantParams.plant_configuration``: dead weight and no axial spring, contact damping about
the mean rate of penetration, the motor as the top, rigid or behind the flexible shaft, the
bit-rock law of ``sim.model._kernel_bitrock`` with its named cutting-face friction term). Its
arrays (profile, state, parameters, mode, work space) are the tuple ``geo`` of
:func:`plant_arrays`; ``S`` mirrors the state for the sensors. What is the rig's own, around
the shared step (:func:`_plant_step`):

- motor drive: ramp setpoint following the target at the acceleration limit, PI speed loop,
  torque limit with anti-windup, states DISABLED/READY/RUNNING/QUICK_STOP/FAULT, host
  heartbeat watchdog; its torque is the plant's input, held over a substep;
- the inputs of each substep: the stack's dead weight, mass and inertia, the rock's
  heterogeneity (a zero-mean fluctuation of the cutting torque coefficient), the torque-spike
  fault (an external torque on the bit), the mean rate of penetration;
- sensors at every tick: lateral whirl orbit, charge-amplifier drift and saturation, white
  noise (one standard normal per tick and channel, drawn by the node), stuck/noise-burst
  faults, quantisation and clamping to the DBC ranges when packing.

Numba's on-disk cache keys this file only, but the model's kernel is compiled into
:func:`run_chunk`: :func:`_drop_stale_cache` therefore removes this module's cached kernels
when ``sim/model/_kernel*.py`` changed since they were built.
"""

from __future__ import annotations

import hashlib
import math
from pathlib import Path

import numpy as np
from numba import njit

from sim.model import _kernel as model_kernel
from sim.model import _kernel_bitrock as bitrock
from sim.model import _kernel_layout as layout
from sim.model.simulate import SAMPLE_COLUMNS
from sim.rig.config import PlantParams

# sim.model's parameter and diag indices this kernel sets and reads
MP_H, MP_LOAD, MP_MASS, MP_INV_MASS = layout.P_H, layout.P_LOAD, layout.P_MASS, layout.P_INV_MASS
MP_INV_INERTIA, MP_T_BIT, MP_T_TOP = layout.P_INV_INERTIA, layout.P_T_BIT, layout.P_T_TOP
MP_V_REF, MP_CTQ, MP_CA = layout.P_V_REF, layout.P_CTQ, layout.P_CA
MD_DEPTH, MD_FCUT, MD_FF = layout.D_DEPTH, layout.D_FCUT, layout.D_FF
MD_WOB, MD_TOB, MW_DIAG = layout.D_WOB, layout.D_TOB, layout.WORK_DIAG


def _drop_stale_cache() -> None:
    """Delete this module's numba cache files if sim.model's kernel sources changed."""
    try:
        cache_dir = Path(__file__).resolve().parent / "__pycache__"
        digest = hashlib.sha256()
        for source in sorted(Path(model_kernel.__file__).resolve().parent.glob("_kernel*.py")):
            digest.update(source.read_bytes())
        stamp = cache_dir / "kernel.model-sources.sha256"
        if stamp.is_file() and stamp.read_text() == digest.hexdigest():
            return
        for cached in cache_dir.glob("kernel.*.nb[ic]"):
            cached.unlink()
        cache_dir.mkdir(exist_ok=True)
        stamp.write_text(digest.hexdigest())
    except OSError:  # a read-only install: numba's own cache rules apply
        pass


_drop_stale_cache()

# ---- message indices (kernel order) and their devices --------------------------------------
M_MOTOR, M_DYN_FXY, M_DYN_FZMZ, M_ENC_TOP, M_ENC_BOT, M_EDDY, M_LVDT, M_LOAD = range(8)
M_HB0 = 8  # HB_MOTOR .. HB_LOADCELL = 8 .. 14, in device order
N_MESSAGES = 15
D_MOTOR, D_DYNO, D_ENC_TOP, D_ENC_BOT, D_EDDY, D_LVDT, D_LOAD = range(7)
N_DEVICES = 7

# ---- motor states and fault codes (VAL_ tables of the DBC) ---------------------------------
ST_DISABLED, ST_READY, ST_RUNNING, ST_QUICK_STOP, ST_FAULT = 0, 1, 2, 3, 4
FAULT_NONE, FAULT_HEARTBEAT_LOST, FAULT_OVERCURRENT, FAULT_OVERSPEED, FAULT_BUS_OFF = 0, 1, 2, 3, 4
STATUS_OK, STATUS_WARNING, STATUS_SENSOR_FAULT, STATUS_SATURATED = 0, 1, 2, 3
NMT_BOOT, NMT_OPERATIONAL = 0, 5

# ---- float state S --------------------------------------------------------------------------
(
    S_TH_M, S_W_M, S_TH_B, S_W_B, S_U, S_V, S_RAMP, S_INTEG, S_TAU, S_TOB, S_FZ, S_FX, S_FY,
    S_VLP, S_HB_T, S_TARGET, S_ACCEL, S_WDEAD, S_MASS, S_JBHA, S_LOADF, S_DRIFT_FX, S_DRIFT_FY,
    S_DRIFT_FZ, S_DRIFT_MZ, S_WC, S_WCONT, S_LAT_X, S_LAT_Y, S_D, S_HET,
) = range(31)
N_S = 31

# ---- integer state Q ------------------------------------------------------------------------
Q_SUB, Q_STATE, Q_FAULT, Q_ENABLE, Q_QS, Q_RESET, Q_HB, Q_ARMED, Q_FAULT_REQ, Q_BRAKING = range(10)
N_Q = 10

# ---- parameters P (the rig's own: motor drive, sensors, rock, lateral orbit; the plant's
# coefficients are the model's, set by PlantParams.plant_configuration) ----------------
(
    P_H, P_SPT, P_JM, P_WMAX, P_TMAX, P_AMAX, P_QSDEC, P_KP, P_KI, P_WDOG, P_FLEX, P_JPIPE,
    P_A, P_EPS, P_MU, P_TLP, P_P0, P_CX, P_CY, P_ECC, P_WN, P_ZETA_L, P_CLEAR, P_COMPL,
    P_TLOAD, P_N_FX, P_N_FY, P_N_FZ, P_N_MZ, P_DR_FX, P_DR_FY, P_DR_FZ, P_DR_MZ, P_N_ENC,
    P_N_EDDY, P_N_LVDT, P_N_LOAD, P_N_MRPM, P_N_MNM, P_S_FX, P_S_FY, P_S_FZ, P_S_MZ, P_SAT,
    P_CPR_TOP, P_CPR_BOT, P_LV_G, P_LV_O, P_EX_G, P_EX_O, P_EY_G, P_EY_O, P_LC_G, P_LC_O,
    P_HGRID, P_HET_A, P_HET_TAU,
) = range(57)
N_P = 57

# ---- columns of the message table: period (ticks), data slots, frame id, dlc ---------------
MT_PERIOD, MT_DATA, MT_ID, MT_DLC = range(4)
N_MT = 4

# ---- command columns C, fault columns F (per device row) -------------------------------------
C_T, C_TARGET_RPM, C_ENABLE, C_QS, C_RESET, C_ACCEL_RPM_S, C_HB = range(7)
N_C = 7
F_STUCK_FROM, F_STUCK_TO, F_NOISE_FROM, F_NOISE_TO, F_NOISE_GAIN, F_SPIKE_FROM, F_SPIKE_TO, F_SPIKE_NM = range(8)
N_F = 8

# ---- noise channels (one standard normal per tick and channel) -------------------------------
(
    N_FX, N_FY, N_FZ, N_MZ, N_ENC_TOP, N_ENC_BOT, N_EDDY_X, N_EDDY_Y, N_LVDT, N_LOAD,
    N_MOTOR_RPM, N_MOTOR_NM, N_ROCK,
) = range(13)
N_NOISE = 13

RAD_S_TO_RPM = 60.0 / (2.0 * math.pi)
TWO_PI = 2.0 * math.pi


@njit(cache=True)
def _ramp(value: float, target: float, rate: float, h: float) -> float:
    step = rate * h
    if target > value + step:
        return value + step
    if target < value - step:
        return value - step
    return target


# the bit-rock law: sim.model's one implementation, compiled into this kernel
_cutting_torque = njit(cache=True)(bitrock.cutting_torque)


@njit(cache=True)
def _trip(S: np.ndarray, Q: np.ndarray, code: int) -> None:
    if Q[Q_STATE] != ST_FAULT:
        Q[Q_STATE] = ST_FAULT
        Q[Q_FAULT] = code
        S[S_RAMP] = S[S_W_M]


@njit(cache=True)
def _apply_command(S: np.ndarray, Q: np.ndarray, P: np.ndarray, cmd: np.ndarray, t: float) -> None:
    hb = int(cmd[C_HB])
    if Q[Q_ARMED] == 0 or hb != Q[Q_HB]:
        Q[Q_HB] = hb
        S[S_HB_T] = t
        Q[Q_ARMED] = 1
    reset = int(cmd[C_RESET])
    if reset == 1 and Q[Q_RESET] == 0 and Q[Q_STATE] == ST_FAULT:
        Q[Q_STATE] = ST_DISABLED
        Q[Q_FAULT] = FAULT_NONE
        S[S_HB_T] = t  # a reset restarts the heartbeat watchdog
        S[S_RAMP] = S[S_W_M]
        S[S_INTEG] = 0.0
    Q[Q_RESET] = reset
    Q[Q_ENABLE] = int(cmd[C_ENABLE])
    Q[Q_QS] = int(cmd[C_QS])
    target = cmd[C_TARGET_RPM] / RAD_S_TO_RPM
    target = min(target, P[P_WMAX])
    target = max(target, -P[P_WMAX])
    S[S_TARGET] = target
    accel = cmd[C_ACCEL_RPM_S] / RAD_S_TO_RPM
    if accel <= 0.0 or accel > P[P_AMAX]:
        accel = P[P_AMAX]
    S[S_ACCEL] = accel


@njit(cache=True)
def _motor_torque(S: np.ndarray, Q: np.ndarray, P: np.ndarray, h: float) -> float:
    """Drive state machine, speed ramp and PI loop with acceleration feed-forward."""
    state = Q[Q_STATE]
    w_m = S[S_W_M]
    r_old = S[S_RAMP]
    if state == ST_FAULT:
        S[S_RAMP] = _ramp(S[S_RAMP], 0.0, P[P_QSDEC], h)
        if S[S_RAMP] == 0.0 and abs(w_m) < 1e-3:
            S[S_INTEG] = 0.0
            return 0.0  # power stage off once stopped
    elif Q[Q_ENABLE] == 0:
        # disable operation: brake to standstill at the quick-stop ramp, then power stage off
        Q[Q_STATE] = ST_DISABLED
        if Q[Q_BRAKING] == 0 and abs(w_m) >= 1e-3:
            Q[Q_BRAKING] = 1
            S[S_RAMP] = w_m
        if Q[Q_BRAKING] == 1:
            S[S_RAMP] = _ramp(S[S_RAMP], 0.0, P[P_QSDEC], h)
            if S[S_RAMP] == 0.0 and abs(w_m) < 1e-3:
                Q[Q_BRAKING] = 0
        if Q[Q_BRAKING] == 0:
            S[S_RAMP] = 0.0
            S[S_INTEG] = 0.0
            return 0.0
    elif Q[Q_QS] == 1:
        Q[Q_BRAKING] = 0
        Q[Q_STATE] = ST_QUICK_STOP
        S[S_RAMP] = _ramp(S[S_RAMP], 0.0, P[P_QSDEC], h)
    else:
        if Q[Q_BRAKING] == 1:  # enabled again while braking: follow the target from here
            Q[Q_BRAKING] = 0
        S[S_RAMP] = _ramp(S[S_RAMP], S[S_TARGET], S[S_ACCEL], h)
        if S[S_TARGET] == 0.0 and S[S_RAMP] == 0.0 and abs(w_m) < 1e-3:
            Q[Q_STATE] = ST_READY
        else:
            Q[Q_STATE] = ST_RUNNING
    inertia = P[P_JM] + P[P_JPIPE]
    if P[P_FLEX] == 0.0:
        inertia += S[S_JBHA]
    err = S[S_RAMP] - w_m
    tau = P[P_KP] * err + S[S_INTEG] + inertia * (S[S_RAMP] - r_old) / h
    if tau > P[P_TMAX]:
        tau = P[P_TMAX]
    elif tau < -P[P_TMAX]:
        tau = -P[P_TMAX]
    else:
        S[S_INTEG] += P[P_KI] * err * h
    return float(tau)


@njit(cache=True)
def _plant_step(
    S: np.ndarray, Q: np.ndarray, P: np.ndarray, geo: tuple,  # type: ignore[type-arg]
    tau: float, spike: float, h: float,
) -> None:
    """One substep of the plant: ``sim.model``'s step function on the rig's configuration.

    Sets this substep's inputs (dead weight and mass of the stack, the BHA's inertia, the
    drive's torque, the mean rate of penetration the contact damping acts about, the rock's
    strength now, the torque spike), takes one step of ``sim.model._kernel.run_steps`` (RK4
    with located stick, contact and wear-flat switches, the blades cutting the profile) and
    mirrors the state and the forces into ``S``.
    """
    S[S_TAU] = tau
    y, par, mode, work, stats, samples = geo[7], geo[8], geo[9], geo[10], geo[11], geo[12]
    par[MP_LOAD] = S[S_WDEAD]
    par[MP_MASS] = S[S_MASS]
    par[MP_INV_MASS] = 1.0 / S[S_MASS]
    if P[P_FLEX] == 0.0:
        par[MP_INV_INERTIA] = 1.0 / (P[P_JM] + P[P_JPIPE] + S[S_JBHA])
        par[MP_T_BIT] = tau - spike
    else:
        par[MP_INV_INERTIA] = 1.0 / S[S_JBHA]
        par[MP_T_TOP] = tau
        par[MP_T_BIT] = -spike
    par[MP_V_REF] = S[S_VLP]
    strength = 1.0 + P[P_HET_A] * S[S_HET]  # rock heterogeneity: the cutting torque fluctuates
    strength = max(strength, 0.2)
    par[MP_CTQ] = _cutting_torque(1.0, P[P_A], strength * P[P_EPS])
    model_kernel.run_steps(y, par, geo[0], geo[1], geo[2], geo[3], geo[4], geo[5], mode, work,
                           h, 1, 0, samples, stats, 0, 0)
    S[S_U] = y[0]
    S[S_V] = y[1]
    S[S_TH_B] = y[2]
    S[S_W_B] = y[3]
    S[S_TH_M] = y[4]
    S[S_W_M] = y[6]
    S[S_D] = work[MW_DIAG + MD_DEPTH]
    S[S_WC] = work[MW_DIAG + MD_FCUT]
    S[S_WCONT] = work[MW_DIAG + MD_FF]
    # the dynamometer carries the rock's force and the contact damping
    S[S_FZ] = work[MW_DIAG + MD_WOB] + par[MP_CA] * (y[1] - S[S_VLP])
    S[S_TOB] = work[MW_DIAG + MD_TOB] + spike
    S[S_VLP] += (y[1] - S[S_VLP]) * h / P[P_TLP]
    S[S_LOADF] += (S[S_FZ] - S[S_LOADF]) * h / P[P_TLOAD]


def plant_arrays(params: PlantParams) -> tuple:  # type: ignore[type-arg]
    """The plant's arrays, ``geo`` of :func:`run_chunk`: ``sim.model._kernel``'s bottom-hole
    profile (theta, kidx, old_v, old_s, prof_v, prof_s; flat at the bit), the blade depths,
    and its step's state y, parameters (the rig's configuration,
    :meth:`PlantParams.plant_configuration`), mode, work space, statistics and samples.
    Blade 0 is at angle 0, blade j trails blade j-1 by ``blade_spacing[j]`` (blade 0 trails
    the last by ``blade_spacing[0]``)."""
    spacing = params.blade_spacing_rad
    n = len(spacing)
    theta = np.zeros(n)
    for j in range(1, n):
        theta[j] = theta[j - 1] - spacing[j]
    cells = params.profile_cells
    hgrid = 2.0 * math.pi / cells
    geo = (theta, np.zeros(n, dtype=np.int64), np.zeros(n), np.zeros(n), np.zeros(cells),
           np.zeros(cells), np.zeros(n), np.zeros(layout.NY), np.zeros(layout.NPAR),
           np.zeros(layout.NMODE), np.zeros(layout.WORK), np.zeros(layout.NSTATS),
           np.zeros((0, len(SAMPLE_COLUMNS))))  # (no samples: sample_every = 0)
    par = geo[8]
    params.plant_configuration().fill(par)
    par[MP_H] = hgrid
    par[layout.P_INV_H] = 1.0 / hgrid
    model_kernel.steady_profile(0.0, 0.0, 0.0, theta, geo[1], geo[2], geo[3], geo[4], geo[5],
                                hgrid)
    return geo


@njit(cache=True)
def _lateral_forces(S: np.ndarray, P: np.ndarray, geo: tuple) -> None:  # type: ignore[type-arg]
    """Lateral bit force: the tangential blade forces, which uneven blades do not cancel."""
    theta, kidx, old_v, old_s, prof_v, prof_s, depths = (geo[0], geo[1], geo[2], geo[3],
                                                         geo[4], geo[5], geo[6])
    fx = 0.0
    fy = 0.0
    if S[S_W_B] > 0.0:
        model_kernel.blade_depths(S[S_U], S[S_TH_B], theta, kidx, old_v, old_s, prof_v, prof_s,
                                  P[P_HGRID], depths)
        n = theta.shape[0]
        for j in range(n):
            dj = max(0.0, depths[j])
            f = P[P_A] * P[P_EPS] * dj + P[P_MU] * S[S_WCONT] / n
            ang = S[S_TH_B] + theta[j]
            fx -= f * math.sin(ang)
            fy += f * math.cos(ang)
    S[S_FX] = fx
    S[S_FY] = fy


@njit(cache=True)
def _pack(buf: np.ndarray, row: int, m: int, vals: np.ndarray, LF: np.ndarray, LI: np.ndarray) -> None:
    word = np.uint64(0)
    for k in range(LI.shape[1]):
        if LI[m, k, 4] == 0:
            break
        raw = math.floor((vals[k] - LF[m, k, 1]) / LF[m, k, 0] + 0.5)
        if raw < LI[m, k, 2]:
            raw = LI[m, k, 2]
        elif raw > LI[m, k, 3]:
            raw = LI[m, k, 3]
        r = np.int64(raw) & ((np.int64(1) << LI[m, k, 1]) - 1)
        word |= np.uint64(r) << np.uint64(LI[m, k, 0])
    for b in range(8):
        buf[row, b] = np.uint8((word >> np.uint64(8 * b)) & np.uint64(0xFF))


@njit(cache=True)
def _saturate(charge: float, limit: float) -> tuple[float, int]:
    if charge > limit:
        return limit, 1
    if charge < -limit:
        return -limit, 1
    return charge, 0


@njit(cache=True)
def _sample_values(
    m: int, S: np.ndarray, Q: np.ndarray, P: np.ndarray, noise_row: np.ndarray, gain: np.ndarray,
    counters: np.ndarray, boot: np.ndarray, vals: np.ndarray,
) -> None:
    """Physical (DBC-unit) values of message ``m`` at the current state, into ``vals``."""
    c = counters[m]
    if m == M_MOTOR:
        g = gain[D_MOTOR]
        vals[0] = S[S_W_M] * RAD_S_TO_RPM + P[P_N_MRPM] * g * noise_row[N_MOTOR_RPM]
        vals[1] = S[S_TAU] + P[P_N_MNM] * g * noise_row[N_MOTOR_NM]
        vals[2] = Q[Q_STATE]
        vals[3] = STATUS_WARNING if Q[Q_STATE] == ST_FAULT else STATUS_OK
        vals[4] = Q[Q_FAULT]
        vals[5] = c
    elif m == M_DYN_FXY or m == M_DYN_FZMZ:
        g = gain[D_DYNO]
        if m == M_DYN_FXY:
            q1 = (S[S_FX] + P[P_N_FX] * g * noise_row[N_FX]) * P[P_S_FX] + S[S_DRIFT_FX]
            q2 = (S[S_FY] + P[P_N_FY] * g * noise_row[N_FY]) * P[P_S_FY] + S[S_DRIFT_FY]
        else:
            q1 = (S[S_FZ] + P[P_N_FZ] * g * noise_row[N_FZ]) * P[P_S_FZ] + S[S_DRIFT_FZ]
            q2 = (S[S_TOB] + P[P_N_MZ] * g * noise_row[N_MZ]) * P[P_S_MZ] + S[S_DRIFT_MZ]
        q1, s1 = _saturate(q1, P[P_SAT])
        q2, s2 = _saturate(q2, P[P_SAT])
        vals[0] = q1
        vals[1] = q2
        vals[2] = s1 + 2 * s2
        vals[3] = STATUS_SATURATED if (s1 + s2) > 0 else STATUS_OK
        vals[4] = c
    elif m == M_ENC_TOP or m == M_ENC_BOT:
        if m == M_ENC_TOP:
            theta, w, cpr, d, ch = S[S_TH_M], S[S_W_M], P[P_CPR_TOP], D_ENC_TOP, N_ENC_TOP
        else:
            theta, w, cpr, d, ch = S[S_TH_B], S[S_W_B], P[P_CPR_BOT], D_ENC_BOT, N_ENC_BOT
        count = np.int64(math.floor(theta * cpr / TWO_PI)) % 65536
        vals[0] = count
        vals[1] = w + P[P_N_ENC] * gain[d] * noise_row[ch]
        vals[2] = STATUS_OK
        vals[3] = c
    elif m == M_EDDY:
        g = gain[D_EDDY]
        vx = (S[S_LAT_X] - P[P_EX_O]) / P[P_EX_G] + P[P_N_EDDY] * g * noise_row[N_EDDY_X]
        vy = (S[S_LAT_Y] - P[P_EY_O]) / P[P_EY_G] + P[P_N_EDDY] * g * noise_row[N_EDDY_Y]
        vals[0] = vx
        vals[1] = vy
        out = vx < -16.384 or vx > 16.3835 or vy < -16.384 or vy > 16.3835
        vals[2] = STATUS_SATURATED if out else STATUS_OK
        vals[3] = c
    elif m == M_LVDT:
        pos = P[P_P0] + S[S_U]
        v = (pos - P[P_LV_O]) / P[P_LV_G] + P[P_N_LVDT] * gain[D_LVDT] * noise_row[N_LVDT]
        vals[0] = v
        vals[1] = STATUS_SATURATED if (v < 0.0 or v > 16.777215) else STATUS_OK
        vals[2] = c
    elif m == M_LOAD:
        mv = (S[S_LOADF] - P[P_LC_O]) / P[P_LC_G] + P[P_N_LOAD] * gain[D_LOAD] * noise_row[N_LOAD]
        vals[0] = mv
        vals[1] = STATUS_OK
        vals[2] = c
    else:
        d = m - M_HB0
        if boot[d] == 1:
            vals[0] = NMT_BOOT
            boot[d] = 0
        else:
            vals[0] = NMT_OPERATIONAL
        vals[1] = c


@njit(cache=True)
def run_chunk(
    n_sub: int,
    S: np.ndarray,
    Q: np.ndarray,
    P: np.ndarray,
    geo: tuple,  # type: ignore[type-arg]
    cmds: np.ndarray,
    n_cmds: int,
    noise: np.ndarray,
    noise_row0: int,
    F: np.ndarray,
    messages: np.ndarray,
    counters: np.ndarray,
    boot: np.ndarray,
    held: np.ndarray,
    held_ok: np.ndarray,
    LF: np.ndarray,
    LI: np.ndarray,
    row0: int,
    out_t: np.ndarray,
    out_id: np.ndarray,
    out_dlc: np.ndarray,
    out_data: np.ndarray,
    out_msg: np.ndarray,
    out_sub: np.ndarray,
) -> int:
    """Advance ``n_sub`` substeps; return the number of frames packed.

    The chunk's ticks take their noise from rows ``noise_row0, noise_row0 + 1, ...`` of
    ``noise``. ``messages`` is the message table (``MT_*`` columns: period in ticks, data
    slots a stuck sensor freezes, frame id, dlc). Frame ``i`` of the chunk is written as
    columns at row ``row0 + i`` of ``out_t`` (its sample time, substep count times substep),
    ``out_id``, ``out_dlc`` and ``out_data`` (the payload, zero past the dlc), and at row
    ``i`` of ``out_msg`` (message index) and ``out_sub`` (substep count).
    """
    h = P[P_H]
    spt = int(P[P_SPT])
    tick_s = h * spt
    n_out = 0
    ci = 0
    vals = np.zeros(8)
    gain = np.ones(N_DEVICES)
    tick_in_chunk = 0
    for _ in range(n_sub):
        sub = Q[Q_SUB]
        t = sub * h
        while ci < n_cmds and cmds[ci, C_T] <= t + 1e-12:
            _apply_command(S, Q, P, cmds[ci], t)
            ci += 1
        if Q[Q_FAULT_REQ] != 0:
            _trip(S, Q, Q[Q_FAULT_REQ])
            Q[Q_FAULT_REQ] = 0
        if Q[Q_ARMED] == 1 and Q[Q_STATE] != ST_FAULT and t - S[S_HB_T] > P[P_WDOG] + 1e-9:
            _trip(S, Q, FAULT_HEARTBEAT_LOST)
        if abs(S[S_W_M]) > 1.1 * P[P_WMAX]:
            _trip(S, Q, FAULT_OVERSPEED)
        tau = _motor_torque(S, Q, P, h)
        spike = 0.0
        if F[D_DYNO, F_SPIKE_FROM] <= t < F[D_DYNO, F_SPIKE_TO]:
            span = F[D_DYNO, F_SPIKE_TO] - F[D_DYNO, F_SPIKE_FROM]
            spike = F[D_DYNO, F_SPIKE_NM] * math.sin(math.pi * (t - F[D_DYNO, F_SPIKE_FROM]) / span)
        _plant_step(S, Q, P, geo, tau, spike, h)
        sub += 1
        Q[Q_SUB] = sub
        if sub % spt != 0:
            continue
        # ---- a 1 ms tick: lateral orbit, drifts, then every frame due now
        tick = sub // spt
        t_now = sub * h
        _lateral_forces(S, P, geo)
        wb = S[S_W_B]
        q = wb / P[P_WN]
        radius = P[P_ECC] * q * q / math.sqrt((1.0 - q * q) ** 2 + (2.0 * P[P_ZETA_L] * q) ** 2)
        radius = min(radius, P[P_CLEAR])
        S[S_LAT_X] = P[P_CX] + radius * math.cos(S[S_TH_B]) + P[P_COMPL] * S[S_FX]
        S[S_LAT_Y] = P[P_CY] + radius * math.sin(S[S_TH_B]) + P[P_COMPL] * S[S_FY]
        S[S_DRIFT_FX] += P[P_DR_FX] * tick_s
        S[S_DRIFT_FY] += P[P_DR_FY] * tick_s
        S[S_DRIFT_FZ] += P[P_DR_FZ] * tick_s
        S[S_DRIFT_MZ] += P[P_DR_MZ] * tick_s
        for d in range(N_DEVICES):
            if F[d, F_NOISE_FROM] <= t_now < F[d, F_NOISE_TO]:
                gain[d] = F[d, F_NOISE_GAIN]
            else:
                gain[d] = 1.0
        noise_row = noise[noise_row0 + tick_in_chunk]
        tick_in_chunk += 1
        # rock heterogeneity: an Ornstein-Uhlenbeck process of unit variance, per tick
        decay = tick_s / P[P_HET_TAU]
        S[S_HET] += -S[S_HET] * decay + math.sqrt(2.0 * decay) * noise_row[N_ROCK]
        for m in range(N_MESSAGES):
            if tick % messages[m, MT_PERIOD] != 0:
                continue
            if m == M_MOTOR:
                dev = D_MOTOR
            elif m <= M_DYN_FZMZ:
                dev = D_DYNO
            elif m < M_HB0:
                dev = m - 1
            else:
                dev = m - M_HB0
            _sample_values(m, S, Q, P, noise_row, gain, counters, boot, vals)
            nd = messages[m, MT_DATA]
            if nd > 0:
                if F[dev, F_STUCK_FROM] <= t_now < F[dev, F_STUCK_TO] and held_ok[m] == 1:
                    for k in range(nd):
                        vals[k] = held[m, k]
                else:
                    for k in range(nd):
                        held[m, k] = vals[k]
                    held_ok[m] = 1
            row = row0 + n_out
            _pack(out_data, row, m, vals, LF, LI)
            out_t[row] = sub * h
            out_id[row] = messages[m, MT_ID]
            out_dlc[row] = messages[m, MT_DLC]
            out_msg[n_out] = m
            out_sub[n_out] = sub
            n_out += 1
            counters[m] = (counters[m] + 1) % 256
    return n_out
