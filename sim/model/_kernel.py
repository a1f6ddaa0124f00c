# mypy: disallow-untyped-defs=False, disallow-incomplete-defs=False
# (numba kernels: their types are numba's signatures, see _kernel_aot.SIGNATURES)
"""Compiled (numba) kernel of the drill-string simulation. Imported only when a simulation runs.

Everything here works on plain arrays; ``sim.model.simulate`` owns the Python API and the
documentation of the scheme. Layouts:

* ``y``   float64[NY]: x, x', phi, phi', top angle, top axial position, top speed (in the
  configuration's units: dimensionless for the paper's model, SI for the rig).
* ``par`` float64[NPAR]: see the ``P_*`` indices (the coefficients of the one set of
  equations of motion, written out in ``_kernel_layout``, and the current inputs).
* ``prof_v``, ``prof_s`` float64[N]: bottom-hole profile on a uniform rock-angle grid
  (spacing h = 2 pi / N): the deepest axial position cut at each grid angle and the slope
  d(position)/d(angle) there (cubic Hermite interpolation in angle).
* ``mode`` float64[NMODE]: the switch mode of the hybrid system (rotation ``ROT_*``, axial
  ``AX_*``, contact, valid flag); it selects the branch of every switch in :func:`rhs`, and
  :func:`run_steps` changes it only at located switches (:func:`resolve`).
* per blade j: ``theta[j]`` angular offset on the bit, ``kidx[j]`` unwrapped index of the last
  grid point the blade has passed, ``old_v[j]``/``old_s[j]`` that point's profile value and
  slope from before the blade's own pass (the surface ahead of the blade is interpolated
  between them and the next grid point, which the blade has not cut yet).

The same profile functions serve the physical-unit bit-rock interaction (units are the
caller's: positions in m and angles in rad there).
"""

from __future__ import annotations

import math

from numba import njit

from sim.model import _kernel_bitrock as bitrock
from sim.model._kernel_layout import (  # noqa: F401 - re-exported for the callers
    AX_DOWN,
    AX_FREE,
    AX_HOLD,
    AX_PIN,
    AX_UP,
    D_CONTACT,
    D_DEPTH,
    D_FCUT,
    D_FF,
    D_G_AX,
    D_G_AX2,
    D_G_CONTACT,
    D_G_ROT,
    D_G_ROT2,
    D_TOB,
    D_WOB,
    M_AX,
    M_CON,
    M_ROT,
    M_VALID,
    NDIAG,
    NG,
    NMODE,
    NPAR,
    NSTATS,
    NY,
    O_BLADES,
    O_MODE,
    O_PAR,
    O_STATS,
    O_WORK,
    O_Y,
    P_CA,
    P_CB,
    P_CF,
    P_CF_CV,
    P_CF_DELTA,
    P_CF_DMU,
    P_CF_WS,
    P_CTQ,
    P_CW,
    P_H,
    P_INV_H,
    P_INV_INERTIA,
    P_INV_MASS,
    P_INV_TOP_INERTIA,
    P_KA,
    P_KT,
    P_LOAD,
    P_MASS,
    P_PSI,
    P_T_BIT,
    P_T_TOP,
    P_TF,
    P_TOP_DAMP,
    P_TOP_MODE,
    P_TOP_SPEED,
    P_TOP_V,
    P_V_REF,
    P_WF,
    ROT_BWD,
    ROT_FWD,
    ROT_STUCK,
    S_BOUNCE,
    S_CAPPED,
    S_FIRST_MAX,
    S_FIRST_MIN,
    S_LAST_MAX,
    S_LAST_MIN,
    S_STICK,
    S_SWITCHES,
    TOP_DRIVEN,
    TOP_PRESCRIBED,
    TOP_RIGID,
    WORK,
    WORK_DIAG,
    packed_size,
)


@njit(cache=True, inline="always", error_model="numpy")
def surface_ahead(psi_b, k, ov, os, prof_v, prof_s, h, inv_h):
    """Profile height just ahead of a blade at rock angle ``psi_b`` (unwrapped)."""
    mask = prof_v.shape[0] - 1  # the grid size is a power of two
    u = psi_b * inv_h
    m = math.floor(u)
    t = u - m
    mi = int(m)
    if mi == k:
        lv = ov
        ls = os
    else:
        lv = prof_v[mi & mask]
        ls = prof_s[mi & mask]
    ri = (mi + 1) & mask
    rv = prof_v[ri]
    rs = prof_s[ri]
    t2 = t * t
    t3 = t2 * t
    return ((2.0 * t3 - 3.0 * t2 + 1.0) * lv + (t3 - 2.0 * t2 + t) * h * ls
            + (3.0 * t2 - 2.0 * t3) * rv + (t3 - t2) * h * rs)


@njit(cache=True, error_model="numpy")
def blade_depths(x, phi, theta, kidx, old_v, old_s, prof_v, prof_s, h, out):
    """Depth of cut of each blade (may be negative: blade above the surface) into ``out``."""
    for j in range(theta.shape[0]):
        out[j] = x - surface_ahead(phi + theta[j], kidx[j], old_v[j], old_s[j], prof_v, prof_s, h,
                                   1.0 / h)


_face_friction = njit(cache=True, inline="always", error_model="numpy")(
    bitrock.cutting_face_friction)


@njit(cache=True, inline="always", error_model="numpy")
def axial_load(y, par):
    """The axial force on the bit but the rock's: W - Ka (x - x_top) - Ca (x' - v_ref)."""
    return par[P_LOAD] - par[P_KA] * (y[0] - y[5]) - par[P_CA] * (y[1] - par[P_V_REF])


@njit(cache=True, inline="always", error_model="numpy")
def shaft_torque(y, par):
    """The torque the string (shaft) between the top and the bit transmits:
    Kt (top - phi) + Cw (top' - phi'), the top's speed the prescribed one or the state's."""
    top_w = par[P_TOP_SPEED] if par[P_TOP_MODE] == TOP_PRESCRIBED else y[6]
    return par[P_KT] * (y[4] - y[2]) + par[P_CW] * (top_w - y[3])


@njit(cache=True, inline="always", error_model="numpy")
def string_torque(y, par):
    """The torque on the bit but the rock's: the shaft's, - Cb phi' + T_bit."""
    return shaft_torque(y, par) - par[P_CB] * y[3] + par[P_T_BIT]


@njit(cache=True, error_model="numpy")
def rhs(y, par, theta, kidx, old_v, old_s, prof_v, prof_s, rot, ax, con, dy, diag):
    """Right-hand side in a given switch mode (``rot``, ``ax``, ``con``: see the layout).

    The one set of equations of motion of every plant (``_kernel_layout``: the paper's
    dimensionless model and the rig's SI configuration are parameter sets of it). The mode,
    not the signs of the state, selects the branch of every switch, so that the right-hand
    side is smooth within a mode (a smooth extension past a switch, which the stepper locates
    as the root of a switching function, written into ``diag[D_G_*]``).
    """
    x = y[0]
    xd = y[1]
    phi = y[2]
    phid = y[3]
    h = par[P_H]
    inv_h = par[P_INV_H]
    dc = 0.0
    gmax = -1e300
    for j in range(theta.shape[0]):
        d = x - surface_ahead(phi + theta[j], kidx[j], old_v[j], old_s[j], prof_v, prof_s, h, inv_h)
        if d > gmax:
            gmax = d
        if d > 0.0:
            dc += d
    wfp = par[P_WF]
    f_app = axial_load(y, par)
    t_app = string_torque(y, par)
    g_ax = 1.0
    g_ax2 = 1.0
    t_cut = 0.0
    t_cf = 0.0
    ff = 0.0
    fc = 0.0
    if con == 0:
        # off bottom: the rock exerts nothing
        dc = 0.0
        xdd = f_app * par[P_INV_MASS]
        g_con = -gmax
    else:
        g_con = gmax
        if rot == ROT_FWD:
            # cutting: the rock resists with psi*d axially and d in torque
            fc = par[P_PSI] * dc
            f_cut = f_app - fc
            if ax == AX_DOWN:
                ff = wfp
                xdd = (f_cut - wfp) * par[P_INV_MASS]
                g_ax = xd
            elif ax == AX_UP:
                xdd = f_cut * par[P_INV_MASS]
                g_ax = -xd
            else:  # AX_HOLD: set-valued wear-flat friction at x' = 0
                ff = min(max(f_cut, 0.0), wfp)
                xdd = 0.0
                g_ax = f_cut
                g_ax2 = wfp - f_cut
            t_cut = par[P_CTQ] * dc
            if par[P_CF] != 0.0:  # the named cutting-face friction term (_kernel_bitrock)
                t_cf = par[P_CF] * fc * _face_friction(phid, par[P_CF_DMU], par[P_CF_WS],
                                                       par[P_CF_DELTA], par[P_CF_CV])
        else:
            # no cutting without forward rotation, and no penetration: the rock takes any
            # downward load
            if ax == AX_PIN:
                ff = min(max(f_app, 0.0), wfp)
                xdd = 0.0
                g_ax = f_app
            else:  # AX_UP
                xdd = f_app * par[P_INV_MASS]
                g_ax = -xd
    if wfp > 0.0:
        t_fr = par[P_TF] * ff / wfp
    else:
        t_fr = 0.0
    g_rot2 = 1.0
    if rot == ROT_FWD:
        phidd = (t_app - t_cut - t_fr - t_cf) * par[P_INV_INERTIA]
        tob = t_cut + t_fr + t_cf
        g_rot = phid
    elif rot == ROT_BWD:
        phidd = (t_app + t_fr) * par[P_INV_INERTIA]
        tob = -t_fr
        g_rot = -phid
    else:  # stuck: the torque on bit is whatever holds the bit, within [-t_fr, t_static]
        phidd = 0.0
        tob = t_app
        t_static = par[P_CTQ] * dc
        if par[P_CF] != 0.0:
            t_static += par[P_CF] * par[P_PSI] * dc * _face_friction(
                0.0, par[P_CF_DMU], par[P_CF_WS], par[P_CF_DELTA], par[P_CF_CV])
        g_rot = t_static + t_fr - t_app
        g_rot2 = t_app + t_fr
    dy[0] = xd
    dy[1] = xdd
    dy[2] = phid
    dy[3] = phidd
    dy[5] = par[P_TOP_V]
    mode = par[P_TOP_MODE]
    if mode == TOP_PRESCRIBED:
        dy[4] = par[P_TOP_SPEED]
        dy[6] = 0.0
    elif mode == TOP_DRIVEN:
        top_w = y[6]
        dy[4] = top_w
        dy[6] = (par[P_T_TOP] - par[P_TOP_DAMP] * top_w - shaft_torque(y, par)) * par[
            P_INV_TOP_INERTIA]
    else:  # rigid: the top is the bit
        dy[4] = phid
        dy[6] = phidd
    diag[D_DEPTH] = dc
    diag[D_CONTACT] = 1.0 if con != 0 else 0.0
    diag[D_WOB] = f_app - xdd * par[P_MASS]
    diag[D_TOB] = tob
    diag[D_G_ROT] = g_rot
    diag[D_G_ROT2] = g_rot2
    diag[D_G_CONTACT] = g_con
    diag[D_G_AX] = g_ax
    diag[D_G_AX2] = g_ax2
    diag[D_FCUT] = fc
    diag[D_FF] = ff


@njit(cache=True, error_model="numpy")
def update_profile(phi_a, phi_b, dphi_a, dphi_b, x_a, x_b, dx_a, dx_b,
                   theta, kidx, old_v, old_s, prof_v, prof_s, h):
    """Let every blade cut the grid points it passed between two states.

    ``dphi_*``/``dx_*`` are the derivatives times the interval (cubic Hermite in time; pass
    the plain differences ``phi_b - phi_a`` for linear interpolation). The profile keeps the
    deepest cut: a blade above the surface leaves it as it was.
    """
    mask = prof_v.shape[0] - 1  # the grid size is a power of two
    inv_h = 1.0 / h
    # the Hermite cubics of phi(s) and x(s), s in [0, 1], as polynomials (same for all blades)
    p1 = dphi_a
    p2 = 3.0 * (phi_b - phi_a) - 2.0 * dphi_a - dphi_b
    p3 = 2.0 * (phi_a - phi_b) + dphi_a + dphi_b
    q1 = dx_a
    q2 = 3.0 * (x_b - x_a) - 2.0 * dx_a - dx_b
    q3 = 2.0 * (x_a - x_b) + dx_a + dx_b
    span = phi_b - phi_a
    inv_span = 1.0 / span if span != 0.0 else 0.0
    for j in range(theta.shape[0]):
        mb = int(math.floor((phi_b + theta[j]) * inv_h))
        k = kidx[j]
        while k < mb:
            g = k + 1
            # crossing parameter: phi(s) = g h - theta_j; linear guess, one Newton step
            rel = g * h - theta[j] - phi_a
            s = min(max(rel * inv_span, 0.0), 1.0) if span != 0.0 else 1.0
            fp = p1 + s * (2.0 * p2 + 3.0 * p3 * s)
            if fp > 0.0:
                f = s * (p1 + s * (p2 + s * p3)) - rel
                s = min(max(s - f / fp, 0.0), 1.0)
                fp = p1 + s * (2.0 * p2 + 3.0 * p3 * s)
            xc = x_a + s * (q1 + s * (q2 + s * q3))
            slope = (q1 + s * (2.0 * q2 + 3.0 * q3 * s)) / fp if fp > 0.0 else 0.0
            gi = g & mask
            old_v[j] = prof_v[gi]
            old_s[j] = prof_s[gi]
            if xc > prof_v[gi]:
                # monotone slope (Fritsch-Carlson, against the previous grid point): a blade
                # that crosses a grid point while sinking at almost no rotation leaves a
                # steep step, whose raw slope x'/phi' would make the cubic overshoot
                sec = (xc - prof_v[(g - 1) & mask]) * inv_h
                if abs(slope) > 3.0 * abs(sec):
                    slope = 3.0 * sec
                prof_v[gi] = xc
                prof_s[gi] = slope
            k = g
        while k > mb:  # backward rotation: no cutting, the surface stays
            k -= 1
            old_v[j] = prof_v[k & mask]
            old_s[j] = prof_s[k & mask]
        kidx[j] = k


@njit(cache=True, error_model="numpy")
def _axial_mode(y, par, rot, con, ax, event, dc):
    """Axial mode consistent with ``rot`` and ``con`` at state ``y`` (may set x' to 0).

    ``event`` is the switching function that fired (-1: none, re-derive from the state).
    """
    if con == 0:
        return AX_FREE
    f_app = axial_load(y, par)
    if rot == ROT_FWD:
        wfp = par[P_WF]
        if event == D_G_AX2 and ax == AX_HOLD:
            return AX_DOWN  # the load overcomes the wear-flat friction
        if event == D_G_AX and ax == AX_HOLD:
            return AX_UP  # the rock pushes the bit up
        if event == D_G_AX:  # x' reached 0 moving down or up
            y[1] = 0.0
        elif ax == AX_DOWN or ax == AX_UP or ax == AX_HOLD:
            return ax
        if y[1] > 0.0:
            return AX_DOWN
        if y[1] < 0.0:
            return AX_UP
        f_cut = f_app - par[P_PSI] * dc
        if f_cut > wfp:
            return AX_DOWN
        if f_cut < 0.0:
            return AX_UP
        return AX_HOLD
    if event == D_G_AX and ax == AX_PIN:
        return AX_UP  # lift-off from a pinned contact
    if y[1] > 0.0 or (event == D_G_AX and ax == AX_UP):
        y[1] = 0.0  # a downward velocity is stopped (inelastically): no penetration
    if y[1] < 0.0:
        return AX_UP
    return AX_PIN if f_app >= 0.0 else AX_UP


@njit(cache=True, error_model="numpy")
def resolve(y, par, theta, kidx, old_v, old_s, prof_v, prof_s, rot, ax, con, event, dy, diag):
    """The mode after switching function ``event`` fired at state ``y`` (-1: derive the mode
    from the state). Returns (rot, ax, con); snaps the switched quantity to its boundary
    (phi' or x' to 0, the bit onto the surface at a touchdown or lift-off)."""
    h = par[P_H]
    inv_h = par[P_INV_H]
    if event == D_G_CONTACT or event < 0:
        gmax = -1e300
        surf = 0.0
        for j in range(theta.shape[0]):
            s = surface_ahead(y[2] + theta[j], kidx[j], old_v[j], old_s[j], prof_v, prof_s, h,
                              inv_h)
            if y[0] - s > gmax:
                gmax = y[0] - s
                surf = s
        if event < 0:
            con = 1 if gmax > 0.0 else 0
            rot = ROT_FWD if y[3] > 0.0 else (ROT_BWD if y[3] < 0.0 else ROT_STUCK)
            ax = AX_FREE
        else:
            con = 1 - con
            y[0] = surf
    if event == D_G_ROT:
        if rot == ROT_STUCK:
            rot = ROT_FWD  # break-away forward
        else:
            rot = ROT_STUCK  # phi' reached 0: stick if the static range holds (below)
            y[3] = 0.0
            if par[P_TOP_MODE] == TOP_RIGID:
                y[6] = 0.0  # the top is the bit
    elif event == D_G_ROT2:
        rot = ROT_BWD  # break-away backward
    dc = 0.0
    if con != 0:
        for j in range(theta.shape[0]):
            d = y[0] - surface_ahead(y[2] + theta[j], kidx[j], old_v[j], old_s[j], prof_v,
                                     prof_s, h, inv_h)
            if d > 0.0:
                dc += d
    ax_event = event if (event == D_G_AX or event == D_G_AX2) else -1
    ax = _axial_mode(y, par, rot, con, AX_FREE if event < 0 else ax, ax_event, dc)
    if rot == ROT_STUCK:
        rhs(y, par, theta, kidx, old_v, old_s, prof_v, prof_s, rot, ax, con, dy, diag)
        if diag[D_G_ROT] < 0.0:
            rot = ROT_FWD
        elif diag[D_G_ROT2] < 0.0:
            rot = ROT_BWD
        if rot != ROT_STUCK:
            # (after x' was stopped the forward resistance is at most the static one, so a
            # bit breaking away forward accelerates: no chattering between the two modes)
            ax = _axial_mode(y, par, rot, con, ax, -1, dc)
    return rot, ax, con


@njit(cache=True, error_model="numpy")
def _hermite(y0, f0, y1, f1, hs, s, out):
    """Cubic Hermite interpolant at s in [0, 1] of a step of length hs."""
    s2 = s * s
    s3 = s2 * s
    a0 = 2.0 * s3 - 3.0 * s2 + 1.0
    b0 = (s3 - 2.0 * s2 + s) * hs
    a1 = 3.0 * s2 - 2.0 * s3
    b1 = (s3 - s2) * hs
    for q in range(NY):
        out[q] = a0 * y0[q] + b0 * f0[q] + a1 * y1[q] + b1 * f1[q]


#: ``rhs`` inlined into the RK4 stages (one call site): the hot loop of every run
_rhs_inline = njit(cache=True, inline="always", error_model="numpy")(rhs.py_func)


@njit(cache=True, error_model="numpy")
def _rk4(y0, k1, par, theta, kidx, old_v, old_s, prof_v, prof_s, rot, ax, con, hs,
         k2, k3, k4, ys, y1, diag):
    """One classical RK4 step of length hs in a fixed mode (k1 = f(y0) given) into y1."""
    for stage in range(3):
        if stage == 0:
            src, dst, c = k1, k2, 0.5 * hs
        elif stage == 1:
            src, dst, c = k2, k3, 0.5 * hs
        else:
            src, dst, c = k3, k4, hs
        for q in range(NY):
            ys[q] = y0[q] + c * src[q]
        _rhs_inline(ys, par, theta, kidx, old_v, old_s, prof_v, prof_s, rot, ax, con, dst, diag)
    for q in range(NY):
        y1[q] = y0[q] + hs / 6.0 * (k1[q] + 2.0 * k2[q] + 2.0 * k3[q] + k4[q])


MAX_EVENTS = 16  # switches located per step; beyond, the step ends in its mode


@njit(cache=True, error_model="numpy")
def _interior_min(p0, d0, p1, d1):
    """(s, value) of the minimum over [0, 1] of the cubic Hermite with ends p0, p1 and
    end derivatives d0, d1 (times the step); (1, p1) when the minimum is at an end."""
    c2 = 3.0 * (p1 - p0) - 2.0 * d0 - d1
    c3 = 2.0 * (p0 - p1) + d0 + d1
    best_s = 1.0
    best = p1
    # roots of d0 + 2 c2 s + 3 c3 s^2
    if c3 != 0.0:
        disc = c2 * c2 - 3.0 * c3 * d0
        if disc >= 0.0:
            r = math.sqrt(disc)
            for sr in ((-c2 - r) / (3.0 * c3), (-c2 + r) / (3.0 * c3)):
                if 0.0 < sr < 1.0:
                    val = p0 + sr * (d0 + sr * (c2 + sr * c3))
                    if val < best:
                        best = val
                        best_s = sr
    elif c2 != 0.0:
        sr = -d0 / (2.0 * c2)
        if 0.0 < sr < 1.0:
            val = p0 + sr * (d0 + sr * c2)
            if val < best:
                best = val
                best_s = sr
    return best_s, best


@njit(cache=True, error_model="numpy")
def run_steps(y, par, theta, kidx, old_v, old_s, prof_v, prof_s, mode, work, dt, nsteps,
              sample_every, samples, stats, first_end, last_start):
    """Advance ``nsteps`` steps of ``dt``; returns the number of samples written.

    Each step is RK4 in the current switch mode; when a switching function changes sign over
    the step, its root is located on the step's cubic Hermite interpolant, the step is redone
    up to it, the mode switches (:func:`resolve`) and the rest of the step follows in the new
    mode (an event-driven hybrid integrator: no step straddles a switch).

    ``samples`` rows: x, x', phi, phi', depth of cut, stick flag, bounce flag, wob, tob at the
    start of every ``sample_every``-th step (``sample_every`` <= 0: none, and no ``stats``).
    ``stats`` accumulates the time stuck / off bottom (in steps), phi' min/max over steps
    < ``first_end`` and >= ``last_start``, the number of switches located and of steps that
    reached ``MAX_EVENTS`` of them.
    """
    k1 = work[0:NY]
    k2 = work[NY:2 * NY]
    k3 = work[2 * NY:3 * NY]
    k4 = work[3 * NY:4 * NY]
    ys = work[4 * NY:5 * NY]
    y0 = work[5 * NY:6 * NY]
    f1 = work[6 * NY:7 * NY]
    yi = work[7 * NY:8 * NY]
    fs = work[8 * NY:9 * NY]
    diag = work[WORK_DIAG:WORK_DIAG + NDIAG]  # (the rig reads it after a step)
    diag2 = work[WORK_DIAG + NDIAG:WORK_DIAG + 2 * NDIAG]
    g_end = work[WORK_DIAG + 2 * NDIAG:WORK_DIAG + 2 * NDIAG + NG]
    written = 0
    h = par[P_H]
    if mode[M_VALID] == 0.0:
        rot, ax, con = resolve(y, par, theta, kidx, old_v, old_s, prof_v, prof_s, 0, 0, 0, -1,
                               fs, diag)
        mode[M_VALID] = 1.0
    else:
        rot = int(mode[M_ROT])
        ax = int(mode[M_AX])
        con = int(mode[M_CON])
    # the inputs may have changed since the last call: make the mode consistent
    rhs(y, par, theta, kidx, old_v, old_s, prof_v, prof_s, rot, ax, con, k1, diag)
    for _ in range(MAX_EVENTS):
        ev = -1
        for g in range(NG):
            if diag[D_G_ROT + g] < 0.0:
                ev = D_G_ROT + g
                break
        if ev < 0:
            break
        rot, ax, con = resolve(y, par, theta, kidx, old_v, old_s, prof_v, prof_s, rot, ax, con,
                               ev, fs, diag2)
        rhs(y, par, theta, kidx, old_v, old_s, prof_v, prof_s, rot, ax, con, k1, diag)
    for i in range(nsteps):
        if sample_every > 0:
            stuck = 1.0 if rot == ROT_STUCK else 0.0
            bounce = 1.0 if con == 0 else 0.0
            if i < first_end:
                stats[S_FIRST_MIN] = min(stats[S_FIRST_MIN], y[3])
                stats[S_FIRST_MAX] = max(stats[S_FIRST_MAX], y[3])
            if i >= last_start:
                stats[S_LAST_MIN] = min(stats[S_LAST_MIN], y[3])
                stats[S_LAST_MAX] = max(stats[S_LAST_MAX], y[3])
            if i % sample_every == 0 and written < samples.shape[0]:
                samples[written, 0] = y[0]
                samples[written, 1] = y[1]
                samples[written, 2] = y[2]
                samples[written, 3] = y[3]
                samples[written, 4] = diag[D_DEPTH]
                samples[written, 5] = stuck
                samples[written, 6] = bounce
                samples[written, 7] = diag[D_WOB]
                samples[written, 8] = diag[D_TOB]
                written += 1
        rem = dt
        events = 0
        while True:
            for q in range(NY):
                y0[q] = y[q]
            _rk4(y0, k1, par, theta, kidx, old_v, old_s, prof_v, prof_s, rot, ax, con, rem,
                 k2, k3, k4, ys, y, diag2)
            rhs(y, par, theta, kidx, old_v, old_s, prof_v, prof_s, rot, ax, con, f1, diag2)
            ev = -1
            if events < MAX_EVENTS:
                s_ev = 2.0
                for g in range(NG):
                    g_end[g] = diag2[D_G_ROT + g]
                for g in range(NG):
                    gb = g_end[g]
                    ga = diag[D_G_ROT + g]
                    b = 1.0
                    if gb >= 0.0:
                        # a velocity that dips below 0 and back within the step (a gentle
                        # approach to zero speed): the interior minimum of its cubic
                        comp = -1
                        sg = 1.0
                        if g == D_G_ROT - D_G_ROT and rot != ROT_STUCK:
                            comp = 3  # g = phi' (forward) or -phi' (backward)
                            sg = 1.0 if rot == ROT_FWD else -1.0
                        elif g == D_G_AX - D_G_ROT and (ax == AX_DOWN or ax == AX_UP):
                            comp = 1  # g = x' (down) or -x' (up)
                            sg = 1.0 if ax == AX_DOWN else -1.0
                        if comp < 0 or ga <= 0.0:
                            continue
                        d0 = sg * rem * k1[comp]
                        d1 = sg * rem * f1[comp]
                        # the cubic stays above min(ends) - 4/27 (|d0| + |d1|)
                        if min(ga, gb) > 0.15 * (abs(d0) + abs(d1)):
                            continue
                        b, gb = _interior_min(sg * y0[comp], d0, sg * y[comp], d1)
                        if gb >= 0.0:
                            continue
                    if ga < 0.0:
                        s_root = 0.0
                    else:
                        # Illinois on the Hermite interpolant: g(a) >= 0 > g(b)
                        a = 0.0
                        side = 0
                        for _ in range(60):
                            c = b - gb * (b - a) / (gb - ga)
                            if not (c > a and c < b):
                                c = 0.5 * (a + b)
                            _hermite(y0, k1, y, f1, rem, c, yi)
                            rhs(yi, par, theta, kidx, old_v, old_s, prof_v, prof_s, rot, ax,
                                con, fs, diag2)
                            gc = diag2[D_G_ROT + g]
                            if gc < 0.0:
                                b = c
                                gb = gc
                                if side == -1:
                                    ga *= 0.5
                                side = -1
                            else:
                                a = c
                                ga = gc
                                if side == 1:
                                    gb *= 0.5
                                side = 1
                            if gc == 0.0:  # c is the root (was taken as a, then b returned)
                                b = c
                                break
                            if b - a < 1e-13:
                                break
                        s_root = b
                    if s_root < s_ev:
                        s_ev = s_root
                        ev = D_G_ROT + g
            if ev < 0:
                # no switch: accept the step
                update_profile(y0[2], y[2], rem * k1[2], rem * y[3], y0[0], y[0], rem * k1[0],
                               rem * y[1], theta, kidx, old_v, old_s, prof_v, prof_s, h)
                if sample_every > 0:
                    if rot == ROT_STUCK:
                        stats[S_STICK] += rem / dt
                    if con == 0:
                        stats[S_BOUNCE] += rem / dt
                for q in range(NY):
                    k1[q] = f1[q]
                for q in range(NDIAG):  # (no root was searched: diag2 is the end state's)
                    diag[q] = diag2[q]
                break
            # redo the step up to the switch, switch, go on with the rest
            hs = s_ev * rem
            if hs > 0.0:
                _rk4(y0, k1, par, theta, kidx, old_v, old_s, prof_v, prof_s, rot, ax, con, hs,
                     k2, k3, k4, ys, y, diag2)
                update_profile(y0[2], y[2], hs * k1[2], hs * y[3], y0[0], y[0], hs * k1[0],
                               hs * y[1], theta, kidx, old_v, old_s, prof_v, prof_s, h)
            else:
                for q in range(NY):
                    y[q] = y0[q]
            if sample_every > 0:
                if rot == ROT_STUCK:
                    stats[S_STICK] += hs / dt
                if con == 0:
                    stats[S_BOUNCE] += hs / dt
            rot, ax, con = resolve(y, par, theta, kidx, old_v, old_s, prof_v, prof_s, rot, ax,
                                   con, ev, fs, diag2)
            rhs(y, par, theta, kidx, old_v, old_s, prof_v, prof_s, rot, ax, con, k1, diag)
            events += 1
            if sample_every > 0:
                stats[S_SWITCHES] += 1.0
                if events == MAX_EVENTS:
                    stats[S_CAPPED] += 1.0
            rem -= hs
            if rem <= 1e-12 * dt:
                break
    mode[M_ROT] = rot
    mode[M_AX] = ax
    mode[M_CON] = con
    return written


# ------------------------------------------------------------- packed state
# (layout in sim.model._kernel_layout)


@njit(cache=True, error_model="numpy")
def run_packed(buf, ib, dt, nsteps, sample_every, samples, first_end, last_start):
    """:func:`run_steps` on a packed state (see above)."""
    n = ib[0]
    npts = ib[1]
    ob = O_BLADES
    return run_steps(buf[O_Y:O_Y + NY], buf[O_PAR:O_PAR + NPAR], buf[ob:ob + n], ib[2:2 + n],
                     buf[ob + n:ob + 2 * n], buf[ob + 2 * n:ob + 3 * n],
                     buf[ob + 3 * n:ob + 3 * n + npts], buf[ob + 3 * n + npts:ob + 3 * n + 2 * npts],
                     buf[O_MODE:O_MODE + NMODE], buf[O_WORK:O_WORK + WORK], dt, nsteps,
                     sample_every, samples, buf[O_STATS:O_STATS + NSTATS], first_end, last_start)


@njit(cache=True, error_model="numpy")
def step_packed(buf, ib, dt, nsteps, samples):
    """``nsteps`` steps of ``dt`` on a packed state, no sampling (the rig loop)."""
    run_packed(buf, ib, dt, nsteps, 0, samples, 0, 0)


@njit(cache=True, error_model="numpy")
def steady_profile(x_now, phi_now, v, theta, kidx, old_v, old_s, prof_v, prof_s, h):
    """Fill the profile as left by steady drilling (slope v: x = v * angle) up to now."""
    n = prof_v.shape[0]
    nb = theta.shape[0]
    two_pi = 2.0 * math.pi
    for g in range(n):
        ang = g * h
        best = 1e300
        for i in range(nb):
            dlt = (phi_now + theta[i] - ang) % two_pi
            if dlt < best:
                best = dlt
        prof_v[g] = x_now - v * best
        prof_s[g] = v
    for j in range(nb):
        pb = phi_now + theta[j]
        k = int(math.floor(pb * (1.0 / h)))
        kidx[j] = k
        ang = k * h
        best = 1e300
        for i in range(nb):
            dlt = (phi_now + theta[i] - ang) % two_pi
            if i == j:
                dlt += two_pi
            if dlt < best:
                best = dlt
        old_v[j] = x_now - v * best
        old_s[j] = v
