# mypy: disallow-untyped-defs=False, disallow-incomplete-defs=False
# (numba kernels: their types are numba's signatures, see _kernel_aot.SIGNATURES)
"""Compiled (numba) kernel of the drill-string simulation. Imported only when a simulation runs.

Everything here works on plain arrays; ``sim.model.simulate`` owns the Python API and the
documentation of the scheme. Layouts:

* ``y``   float64[6]: x, x', phi, phi', top angle, top axial position (dimensionless).
* ``par`` float64[NPAR]: see the ``P_*`` indices (model constants and the current inputs).
* ``prof_v``, ``prof_s`` float64[N]: bottom-hole profile on a uniform rock-angle grid
  (spacing h = 2 pi / N): the deepest axial position cut at each grid angle and the slope
  d(position)/d(angle) there (cubic Hermite interpolation in angle).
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

from sim.model._kernel_layout import (  # noqa: F401 - re-exported for the callers
    D_CONTACT,
    D_DEPTH,
    D_TOB,
    D_WOB,
    NDIAG,
    NPAR,
    NSTATS,
    O_BLADES,
    O_PAR,
    O_STATS,
    O_WORK,
    O_Y,
    P_BETA,
    P_H,
    P_INV_H,
    P_KAPPA,
    P_LOAD,
    P_PSI,
    P_TF,
    P_TOP_SPEED,
    P_TOP_V,
    P_WF,
    P_ZETA,
    S_BOUNCE,
    S_FIRST_MAX,
    S_FIRST_MIN,
    S_LAST_MAX,
    S_LAST_MIN,
    S_STICK,
    WORK,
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


@njit(cache=True, error_model="numpy")
def rhs(y, par, theta, kidx, old_v, old_s, prof_v, prof_s, dy, diag):
    """Right-hand side with set-valued friction/contact at exactly zero velocities."""
    x = y[0]
    xd = y[1]
    phi = y[2]
    phid = y[3]
    h = par[P_H]
    inv_h = par[P_INV_H]
    dc = 0.0
    contact = 0.0
    for j in range(theta.shape[0]):
        d = x - surface_ahead(phi + theta[j], kidx[j], old_v[j], old_s[j], prof_v, prof_s, h, inv_h)
        if d > 0.0:
            dc += d
            contact = 1.0
    beta = par[P_BETA]
    wf = par[P_WF] * contact
    f_app = par[P_LOAD] - beta * beta * (x - y[5]) - 2.0 * par[P_ZETA] * beta * xd
    t_app = (y[4] - phi) - 2.0 * par[P_KAPPA] * phid
    if phid > 0.0:
        # cutting: the rock resists with psi*d axially and d in torque
        f_cut = f_app - par[P_PSI] * dc
        if xd > 0.0:
            ff = wf
        elif xd < 0.0:
            ff = 0.0
        else:  # set-valued wear-flat friction at x' = 0
            ff = min(max(f_cut, 0.0), wf)
        xdd = f_cut - ff
        t_cut = dc
    else:
        # no cutting without forward rotation, and no penetration: in contact the rock takes
        # any downward load (x' is captured to 0 on contact, see the stepper)
        if contact > 0.0 and xd >= 0.0:
            xdd = min(f_app, 0.0)
            ff = min(max(f_app, 0.0), wf)
        else:
            xdd = f_app
            ff = 0.0
        t_cut = 0.0
    if wf > 0.0:
        t_fr = par[P_TF] * ff / par[P_WF]
    else:
        t_fr = 0.0
    if phid > 0.0:
        phidd = t_app - t_cut - t_fr
        tob = t_cut + t_fr
    elif phid < 0.0:
        phidd = t_app + t_fr
        tob = -t_fr
    else:  # static range at phi' = 0: [-t_fr, dc + t_fr]
        hi = dc + t_fr
        lo = -t_fr
        if t_app > hi:
            tob = hi
        elif t_app < lo:
            tob = lo
        else:
            tob = t_app
        phidd = t_app - tob
    dy[0] = xd
    dy[1] = xdd
    dy[2] = phid
    dy[3] = phidd
    dy[4] = par[P_TOP_SPEED]
    dy[5] = par[P_TOP_V]
    diag[D_DEPTH] = dc
    diag[D_CONTACT] = contact
    diag[D_WOB] = f_app - xdd if phid > 0.0 or contact > 0.0 else 0.0
    diag[D_TOB] = tob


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
                prof_v[gi] = xc
                prof_s[gi] = slope
            k = g
        while k > mb:  # backward rotation: no cutting, the surface stays
            k -= 1
            old_v[j] = prof_v[k & mask]
            old_s[j] = prof_s[k & mask]
        kidx[j] = k


@njit(cache=True, error_model="numpy")
def run_steps(y, par, theta, kidx, old_v, old_s, prof_v, prof_s, work, dt, nsteps,
              sample_every, samples, stats, first_end, last_start):
    """Advance ``nsteps`` RK4 steps of ``dt``; returns the number of samples written.

    ``samples`` rows: x, x', phi, phi', depth of cut, stick flag, bounce flag, wob, tob at the
    start of every ``sample_every``-th step (``sample_every`` <= 0: none, and no ``stats``).
    ``stats`` accumulates stick / bounce step counts and phi' min/max over steps <
    ``first_end`` and >= ``last_start``.
    """
    k1 = work[0:6]
    k2 = work[6:12]
    k3 = work[12:18]
    k4 = work[18:24]
    ys = work[24:30]
    y0 = work[30:36]
    diag = work[36:36 + NDIAG]
    diag2 = work[36 + NDIAG:36 + 2 * NDIAG]
    written = 0
    h = par[P_H]
    for i in range(nsteps):
        rhs(y, par, theta, kidx, old_v, old_s, prof_v, prof_s, k1, diag)
        if sample_every > 0:
            stuck = 1.0 if y[3] == 0.0 else 0.0
            bounce = 1.0 if diag[D_CONTACT] == 0.0 else 0.0
            stats[S_STICK] += stuck
            stats[S_BOUNCE] += bounce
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
        for q in range(6):
            y0[q] = y[q]
            ys[q] = y[q] + 0.5 * dt * k1[q]
        rhs(ys, par, theta, kidx, old_v, old_s, prof_v, prof_s, k2, diag2)
        for q in range(6):
            ys[q] = y[q] + 0.5 * dt * k2[q]
        rhs(ys, par, theta, kidx, old_v, old_s, prof_v, prof_s, k3, diag2)
        for q in range(6):
            ys[q] = y[q] + dt * k3[q]
        rhs(ys, par, theta, kidx, old_v, old_s, prof_v, prof_s, k4, diag2)
        for q in range(6):
            y[q] = y0[q] + dt / 6.0 * (k1[q] + 2.0 * k2[q] + 2.0 * k3[q] + k4[q])
        update_profile(y0[2], y[2], dt * y0[3], dt * y[3], y0[0], y[0], dt * y0[1], dt * y[1],
                       theta, kidx, old_v, old_s, prof_v, prof_s, h)
        capture(y, y0, par, theta, kidx, old_v, old_s, prof_v, prof_s, ys, diag2)
    return written


# ------------------------------------------------------------- packed state
# (layout in sim.model._kernel_layout)


@njit(cache=True, error_model="numpy")
def run_packed(buf, ib, dt, nsteps, sample_every, samples, first_end, last_start):
    """:func:`run_steps` on a packed state (see above)."""
    n = ib[0]
    npts = ib[1]
    ob = O_BLADES
    return run_steps(buf[O_Y:O_Y + 6], buf[O_PAR:O_PAR + NPAR], buf[ob:ob + n], ib[2:2 + n],
                     buf[ob + n:ob + 2 * n], buf[ob + 2 * n:ob + 3 * n],
                     buf[ob + 3 * n:ob + 3 * n + npts], buf[ob + 3 * n + npts:ob + 3 * n + 2 * npts],
                     buf[O_WORK:O_WORK + WORK], dt, nsteps, sample_every, samples,
                     buf[O_STATS:O_STATS + NSTATS], first_end, last_start)


@njit(cache=True, error_model="numpy")
def step_packed(buf, ib, dt, nsteps, samples):
    """``nsteps`` steps of ``dt`` on a packed state, no sampling (the rig loop)."""
    run_packed(buf, ib, dt, nsteps, 0, samples, 0, 0)


@njit(cache=True, error_model="numpy")
def capture(y, y0, par, theta, kidx, old_v, old_s, prof_v, prof_s, work, diag):
    """Karnopp-type capture at the end of a step.

    phi' that changed sign is set to exactly 0 when the torque at rest lies within the static
    range (stick); x' that changed sign while cutting is set to 0 when the set-valued
    wear-flat friction can hold it; a bit in contact that is not rotating forward cannot
    move down (no penetration without rotation).
    """
    p_a = y0[3]
    p_b = y[3]
    if (p_a > 0.0 and p_b < 0.0) or (p_a < 0.0 and p_b > 0.0):
        y[3] = 0.0
        rhs(y, par, theta, kidx, old_v, old_s, prof_v, prof_s, work, diag)
        if work[3] != 0.0:
            y[3] = p_b
    if y[3] > 0.0:
        x_a = y0[1]
        x_b = y[1]
        if (x_a > 0.0 and x_b < 0.0) or (x_a < 0.0 and x_b > 0.0):
            y[1] = 0.0
            rhs(y, par, theta, kidx, old_v, old_s, prof_v, prof_s, work, diag)
            if work[1] != 0.0:
                y[1] = x_b
    elif y[1] > 0.0:
        rhs(y, par, theta, kidx, old_v, old_s, prof_v, prof_s, work, diag)
        if diag[D_CONTACT] > 0.0:
            y[1] = 0.0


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
