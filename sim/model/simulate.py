"""Time-domain simulation of the drill-string model through stick-slip and bit-bounce.

The model is the general one of ``sim.model.params`` (all terms of the seed's Eqs 6-9) with
the blade angles as a parameter: n equal angles is the uniform model, unequal angles the
seed's non-uniform model (Eq 22 with the axial spring and both dampings kept).

Scheme (what MODEL.md calls "what is hard")
-------------------------------------------
* Bottom-hole profile in angle. The rock surface is kept on a uniform grid of rock angle
  (``profile_points`` per revolution): at each grid angle the deepest axial position any blade
  has cut there, with its slope in angle; it is read with cubic Hermite interpolation. A blade
  at bit angle phi + theta_j cuts d_j = x - surface ahead of it, so the state-dependent delay
  of Eq 9 becomes a constant angle per blade (the blade spacing) and needs no root finding.
  When a blade passes a grid angle it writes the bit's position there, located inside the
  time step by cubic Hermite interpolation of (phi, x) in time, but only if that is deeper
  than what is there: the profile remembers the deepest cut, and a blade that has lifted off
  (d_j < 0) cuts nothing. Backward rotation writes nothing. While the bit sticks the profile
  is frozen. The slope written is limited as Fritsch and Carlson limit a monotone cubic:
  at most 3 times the secant from the previous grid point, so that a grid point crossed
  while the bit sinks at almost no rotation (slope x'/phi' without bound) leaves a step, not
  a cubic that overshoots into a spurious deep surface (it did, on the rig: a depth of cut of
  0.2 m); in smooth drilling the limit never acts.
* Cutting off when the depth of cut is negative: the forces use sum_j max(d_j, 0); a bit with
  no blade below the surface is off bottom (bit-bounce) and feels no rock force at all.
* Set-valued (Karnopp-type) stick, as a switch mode of a hybrid system. The integrator
  carries a mode: rotation forward (cutting), stuck, or backward; in contact or off bottom;
  and axially (in contact) moving down (wear-flat friction wf, H(x') of Eq 6), moving up
  (none), held at x' = 0 while cutting (friction set-valued in [0, wf]) or pinned at x' = 0
  while not cutting (no penetration without rotation: the rock takes any downward load). The
  mode, not the sign of the state at a stage, selects every branch of the right-hand side, so
  all four RK4 stages of a step see the same smooth vector field (a smooth extension past a
  switch). While stuck, phi' = 0 exactly and the torque on bit is whatever holds the bit,
  within the static range [-t_fr, d + t_fr] (t_fr = tf * wear-flat load / wf, the load the
  rock carries clipped to [0, wf]); outside it the bit breaks away.
* Switches located as events. Each mode has switching functions that are >= 0 while it
  holds: phi' (forward) or -phi' (backward); d + t_fr - T and T + t_fr (stuck, T the string's
  torque); the deepest blade's depth of cut (in contact; minus it off bottom); x', -x', the
  cutting load and wf minus it (axially). When one is negative at the end of a step, its root
  is located (Illinois iteration on the step's cubic Hermite interpolant, to 1e-13 of the
  step), the step is redone up to it, the mode switches and the rest of the step follows in
  the new mode. At a switch: phi' reaching 0 sticks when the string's torque lies in the
  static range (else the bit turns back, or, at a touch, goes on); a downward x' is stopped
  (inelastically) when rotation stops or the bit lands while not cutting; a touchdown or
  lift-off puts the bit exactly on the surface. So the bit never creeps: near zero speed it
  sticks or reverses, and a stuck bit neither turns nor sinks.
* Integration: classical RK4 with a fixed step ``dt`` (dimensionless time, time kept as an
  integer number of steps), split at the located switches: 4th order in smooth drilling, and
  no step straddles a switch, so the stick and bounce statistics converge in dt with no
  first-order bias. ``stick_fraction`` and ``bounce_fraction`` are the fractions of time in
  the stuck and off-bottom modes (switch times included). ``DEFAULT_DT`` = 0.005 resolves
  stick-slip and bit-bounce at Table 1's parameters (the torsional period is 2 pi, a blade
  passage 2 pi/(n omega0) ~ 0.2 at the seed's points); the convergence tests halve it.

  The profile grid defaults to the smallest power of two (>= 64 points) whose spacing is at
  most the angle the top turns in one step (:func:`default_profile_points`), so halving dt
  refines both. Measured on the seed's smooth point: halving dt changes phi'/omega0 by less
  than 1e-7 (kick start, dt <= 0.02), with 4th-order convergence from the smooth twist start.
  Through stick-slip only statistics converge (point 3 is chaotic). Measured, perturb 0.01:
  point 2 (periodic stick-slip once saturated) stick fraction 0.0338 over T = 2000 for every
  dt from 0.01 to 0.00125 (0.0462 of the saturated cycle, which is where |phi'| < 1e-5
  omega0 0.0468 of the time); point 3, T = 40000: stick 0.1547 / 0.1547 and bounce 0.0228 /
  0.0230 at dt = 0.005 / 0.0025, within their sampling errors (about 0.7 % and 1.4 %).

Compiled code: the kernel is numba (``sim.model._kernel``, ``cache=True``); the batch and
stepping entry points are also built ahead of time once (``sim.model._kernel_aot``, about
20 s on the first run) so that a short process does not pay numba's import and dispatch.
Both builds give the same numbers bit for bit. ``sim.rig`` calls ``_kernel.run_steps``,
``_kernel.blade_depths`` and ``_kernel.steady_profile`` from its own jit code: their
signatures are a contract. The kernel's equations are general (``_kernel_layout``: mass,
inertia, a prescribed, driven or rigid top, twist damping, the named cutting-face term);
this module fills them with the paper's configuration (``sim.model.plant``), the rig with
its own: one plant.

Two drivers: :func:`simulate` (batch, run to a time, returns a :class:`SimulationResult`) and
:class:`DrillStringSimulator` (explicit state, ``advance(dt, top_speed=..., hook_load=...)``
with inputs changing between calls: the rig loop). The switch mode is part of the packed
state (snapshots include it); it is derived from the state on the first step, and at the
start of every call it is made consistent with the (possibly new) inputs, e.g. a pinned bit
lifts off when the hook takes more than the string's weight.

Initial condition: steady drilling at (omega0, v) (x = v0 tau + offset, phi = omega0 tau +
offset, the profile left by steady drilling) plus a perturbation: a number P sets
phi'(0) = omega0 (1 + P); a 4-sequence adds (dx, dx', dphi, dphi') to (x, x', phi, phi'), and
a fifth value twists the string by turning the top by that angle at tau = 0 (the smoothest
start: the bit's speed and the profile's slope stay continuous). An angle offset dphi moves
the bit without cutting: its blades then face the surface their predecessors left.

Bit-rock interaction in physical units
--------------------------------------
:class:`BitRockInteraction` gives the same profile and cutting/friction law in SI units for a
rig-scale plant (``sim.rig``; the law's terms are ``sim.model._kernel_bitrock``, which the
rig's kernel compiles in)::

    bri = BitRockInteraction(radius_m, blade_angles_rad, eps_Pa, xi, sigma_Pa, wear_flat_m,
                             mu, gamma=1.0, profile_points=512)
    bri.reset(phi_rad=0.0, u_m=0.0, depth_per_rev_m=0.0)   # flat or steady helical bottom
    f = bri.step(phi_rad, phid_rad_s, u_m, ud_m_s, dt_s=None)  # once per plant step
    f.wob_N, f.tob_Nm, f.tob_static_max_Nm, f.depth_of_cut_m (per blade), f.in_contact

``u_m`` is the bit's axial position, positive downward (into the rock); ``phi_rad`` the
unwrapped bit angle, positive forward. ``step`` first lets the blades cut what they passed
since the previous call (Hermite in time when ``dt_s`` is given, else linear), then returns
the rock's reaction at the given state: ``wob_N`` > 0 pushes the bit up, ``tob_Nm`` > 0
resists forward rotation. Rotating forward: W = xi a eps d + Wf, T = a^2 eps d / 2 +
mu gamma a Wf / 2, with d = sum of positive blade depths and Wf = sigma a l while in contact
and not moving up (H(U') of Eq 6). Not rotating forward there is no cutting: at phid == 0
``tob_Nm`` is 0 and the plant decides stick with ``tob_static_max_Nm`` (the breakaway
torque); rotating backward ``tob_Nm`` = -mu gamma a Wf / 2. No penetration without rotation
is the plant's constraint (``in_contact`` tells it when it applies).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from sim.model import _kernel_bitrock as bitrock
from sim.model.params import ModelParams
from sim.model.plant import PlantConfiguration

DEFAULT_DT = 0.005
#: the largest step accepted: a tenth of the torsional time unit (coarser steps resolve
#: neither the switches nor the torsional period 2 pi; a sweep refuses above 0.05)
MAX_DT = 0.1
DEFAULT_PROFILE_POINTS = 512  # of the physical-unit BitRockInteraction
DEFAULT_MAX_SAMPLES = 200_000

SAMPLE_COLUMNS = ("x", "xd", "phi", "phid", "depth_of_cut", "stick", "bounce", "wob", "tob")


def _kernel() -> Any:
    """The numba (jit, cached) kernel."""
    from sim.model import _kernel

    return _kernel


def _fast_kernel() -> Any:
    """Entry points run_packed, step_packed, steady_profile, blade_depths: the ahead-of-time
    compiled build when it can be had (built on first use), else the jit kernel."""
    from sim.model import _kernel_aot

    module = _kernel_aot.load() or _kernel_aot.build()
    return module if module is not None else _kernel()


def kernel_ready() -> bool:
    """True when a simulation can start without compiling anything."""
    from sim.model import _kernel_aot

    return not _kernel_aot.enabled() or _kernel_aot.load() is not None


def _check_profile_points(points: int) -> None:
    if not (isinstance(points, int) and points >= 8 and points & (points - 1) == 0):
        raise ValueError(f"profile_points: expected a power of two >= 8, found {points!r}")


def _perturbation(
    perturb: float | Sequence[float],
) -> tuple[float, float, float, float, float, float]:
    """(relative phi' factor, dx, dx', dphi, dphi', dtop)."""
    if isinstance(perturb, (int, float)):
        if not math.isfinite(perturb):
            raise ValueError(f"perturb: expected a finite number, found {perturb!r}")
        return (float(perturb), 0.0, 0.0, 0.0, 0.0, 0.0)
    values = [float(p) for p in perturb]
    if len(values) not in (4, 5) or not all(math.isfinite(p) for p in values):
        raise ValueError("perturb: expected a number or 4 or 5 offsets (dx, dx', dphi, dphi'"
                         f"[, dtop]), found {perturb!r}")
    values += [0.0] * (5 - len(values))
    return (0.0, values[0], values[1], values[2], values[3], values[4])


def default_profile_points(omega0: float, dt: float) -> int:
    """Profile grid tied to the time step: the smallest power of two (>= 64) whose spacing is
    at most the angle the top turns in one step, so both discretisations refine together."""
    target = 2.0 * math.pi / max(omega0 * dt, 1e-12)
    points = 64
    while points < target and points < (1 << 22):
        points *= 2
    return points


class DrillStringSimulator:
    """The model with explicit state, advanced by fixed RK4 steps (see the module docstring).

    Inputs (dimensionless, changeable between calls to :meth:`advance`): ``top_speed`` (the
    top's angular speed, omega0 at the start), ``hook_load`` (the force the hook takes off the
    string's weight, 0 at the start: the static load on the bit is w0 = ``string_weight`` -
    hook load, and ``string_weight`` = ``model.steady_load(v)``, what steady drilling at v
    needs) and ``top_axial_speed`` (the top's descent rate, v0 = v omega0 at the start).
    ``profile_points`` (a power of two) defaults to :func:`default_profile_points`.
    """

    def __init__(
        self,
        model: ModelParams,
        omega0: float,
        v: float,
        dt: float = DEFAULT_DT,
        perturb: float | Sequence[float] = 0.0,
        profile_points: int | None = None,
    ) -> None:
        if not (0 < dt <= MAX_DT):
            raise ValueError(f"dt: expected a step in (0, {MAX_DT:g}], found {dt!r}")
        if not (omega0 > 0 and math.isfinite(omega0)):
            raise ValueError(f"omega0: expected a speed > 0, found {omega0!r}")
        if not (v >= 0 and math.isfinite(v)):
            raise ValueError(f"v: expected v >= 0, found {v!r}")
        if profile_points is None:
            profile_points = default_profile_points(omega0, dt)
        _check_profile_points(profile_points)
        from sim.model import _kernel_layout as k

        f = _fast_kernel()
        self._k = k
        self._f = f
        self.model = model
        self.omega0 = float(omega0)
        self.v = float(v)
        self.dt = float(dt)
        self.profile_points = profile_points
        n = model.n
        npts = profile_points
        self._buf = np.zeros(k.packed_size(n, npts))
        self._ib = np.zeros(2 + n, dtype=np.int64)
        self._ib[0], self._ib[1] = n, npts
        ob = k.O_BLADES
        # views into the packed state (shared memory)
        self._y = self._buf[k.O_Y:k.O_Y + k.NY]
        self._par = self._buf[k.O_PAR:k.O_PAR + k.NPAR]
        self._stats = self._buf[k.O_STATS:k.O_STATS + k.NSTATS]
        self._theta = self._buf[ob:ob + n]
        self._old_v = self._buf[ob + n:ob + 2 * n]
        self._old_s = self._buf[ob + 2 * n:ob + 3 * n]
        self._prof_v = self._buf[ob + 3 * n:ob + 3 * n + npts]
        self._prof_s = self._buf[ob + 3 * n + npts:ob + 3 * n + 2 * npts]
        self._kidx = self._ib[2:]
        self._state_view = self._y[:4]
        # blade j trails blade j-1 by alpha_j; blade 0 trails the last one by alpha_0
        for j in range(1, n):
            self._theta[j] = self._theta[j - 1] - model.blade_angles_rad[j]
        self._h = 2.0 * math.pi / npts
        par = self._par
        PlantConfiguration.paper(model).fill(par)
        par[k.P_H] = self._h
        par[k.P_INV_H] = 1.0 / self._h
        v0 = self.v * self.omega0
        par[k.P_TOP_SPEED] = self.omega0
        self.string_weight = model.steady_load(self.v)
        par[k.P_LOAD] = self.string_weight
        par[k.P_TOP_V] = v0
        self._i_top_speed = k.O_PAR + k.P_TOP_SPEED
        self._i_load = k.O_PAR + k.P_LOAD
        self._i_top_v = k.O_PAR + k.P_TOP_V
        # steady drilling: spring offsets balance damping and the steady bit forces
        x_s = -2.0 * model.zeta * v0 / model.beta
        phi_s = -(2.0 * model.kappa * self.omega0 + model.steady_torque(self.v))
        f.steady_profile(x_s, phi_s, self.v, self._theta, self._kidx, self._old_v, self._old_s,
                         self._prof_v, self._prof_s, self._h)
        rel, dx, dxd, dphi, dphid, dtop = _perturbation(perturb)
        self._y[:] = (x_s + dx, v0 + dxd, phi_s + dphi, self.omega0 * (1.0 + rel) + dphid,
                      dtop, 0.0, self.omega0)
        self._reseat_blades()
        self._steps = 0
        self._odd_time = 0.0
        self.reset_statistics()
        self._no_samples = np.zeros((0, len(SAMPLE_COLUMNS)))
        self._plans: dict[float, tuple[int, float, bool]] = {}
        self._step_packed = f.step_packed

    def _reseat_blades(self) -> None:
        """Put the blades where the bit angle now is, without cutting (an angle jump).

        A blade moved forward sees the surface its predecessor left; moved back, the deeper
        surface it cut itself.
        """
        mask = self._prof_v.shape[0] - 1
        for j in range(self.model.n):
            k_new = math.floor((self._y[2] + self._theta[j]) * (1.0 / self._h))
            if k_new != self._kidx[j]:
                self._kidx[j] = k_new
                self._old_v[j] = self._prof_v[k_new & mask]
                self._old_s[j] = self._prof_s[k_new & mask]

    def reset_statistics(self) -> None:
        """Zero the stick/bounce counters and the phi' windows of batch runs."""
        st = self._stats
        st[:] = 0.0
        st[self._k.S_FIRST_MIN] = st[self._k.S_LAST_MIN] = np.inf
        st[self._k.S_FIRST_MAX] = st[self._k.S_LAST_MAX] = -np.inf

    # ----------------------------------------------------------------- state
    @property
    def time(self) -> float:
        """Dimensionless time since the start."""
        return self._steps * self.dt + self._odd_time

    @property
    def state(self) -> np.ndarray:
        """Copy of (x, x', phi, phi')."""
        return np.array(self._y[:4])

    @property
    def stuck(self) -> bool:
        """True while the bit sticks (phi' exactly 0, held by the static torque range)."""
        k = self._k
        mode = self._buf[k.O_MODE:k.O_MODE + k.NMODE]
        if mode[k.M_VALID] == 0.0:
            return bool(self._y[3] == 0.0)
        return bool(mode[k.M_ROT] == k.ROT_STUCK)

    def blade_depths(self) -> np.ndarray:
        """Depth of cut of each blade now (negative: above the surface)."""
        out = np.empty(self.model.n)
        self._f.blade_depths(self._y[0], self._y[2], self._theta, self._kidx, self._old_v,
                             self._old_s, self._prof_v, self._prof_s, self._h, out)
        return out

    @property
    def depth_of_cut(self) -> float:
        """Total depth of cut now, sum of the positive blade depths."""
        d = self.blade_depths()
        return float(d[d > 0].sum())

    @property
    def in_contact(self) -> bool:
        """True when at least one blade is below the rock surface."""
        return bool((self.blade_depths() > 0).any())

    @property
    def profile(self) -> np.ndarray:
        """Copy of the bottom-hole profile (deepest cut per grid angle)."""
        return np.array(self._prof_v)

    def snapshot(self) -> SimulatorSnapshot:
        """The whole explicit state (state, inputs, profile, time), to restore later."""
        return SimulatorSnapshot(self._buf.copy(), self._ib.copy(), self._steps, self._odd_time)

    def restore(self, snap: SimulatorSnapshot) -> None:
        """Return to a :meth:`snapshot` of this simulator (same blades and grid)."""
        if snap.buf.shape != self._buf.shape or snap.ib.shape != self._ib.shape:
            raise ValueError("snapshot of a simulator with other blades or profile grid")
        self._buf[:] = snap.buf
        self._ib[:] = snap.ib
        self._steps = snap.steps
        self._odd_time = snap.odd_time

    # --------------------------------------------------------------- driving
    def set_inputs(self, top_speed: float | None = None, hook_load: float | None = None,
                   top_axial_speed: float | None = None) -> None:
        """Change the inputs (they hold until changed again)."""
        if top_speed is not None:
            self._buf[self._i_top_speed] = top_speed
        if hook_load is not None:
            self._buf[self._i_load] = self.string_weight - hook_load
        if top_axial_speed is not None:
            self._buf[self._i_top_v] = top_axial_speed

    def _plan(self, dt: float) -> tuple[int, float, bool]:
        if not (dt > 0 and math.isfinite(dt)):
            raise ValueError(f"dt: expected a duration > 0, found {dt!r}")
        ratio = dt / self.dt
        nsteps = round(ratio)
        if nsteps >= 1 and abs(ratio - nsteps) <= 1e-9 * ratio:
            plan = (nsteps, self.dt, True)
        else:
            nsteps = max(1, math.ceil(ratio))
            plan = (nsteps, dt / nsteps, False)
        if len(self._plans) < 64:
            self._plans[dt] = plan
        return plan

    def advance(self, dt: float, top_speed: float | None = None, hook_load: float | None = None,
                top_axial_speed: float | None = None) -> np.ndarray:
        """Advance by ``dt`` (dimensionless) with the given inputs; returns (x, x', phi, phi').

        ``dt`` is covered by whole steps of the simulator's ``dt`` when it is a multiple of it,
        else by ``ceil(dt / self.dt)`` equal shorter steps. The returned array is a live view
        of the state: copy it to keep it.
        """
        buf = self._buf
        if top_speed is not None:
            buf[self._i_top_speed] = top_speed
        if hook_load is not None:
            buf[self._i_load] = self.string_weight - hook_load
        if top_axial_speed is not None:
            buf[self._i_top_v] = top_axial_speed
        plan = self._plans.get(dt)
        if plan is None:
            plan = self._plan(dt)
        nsteps, step, whole = plan
        if whole:
            self._steps += nsteps
        else:
            self._odd_time += dt
        self._step_packed(buf, self._ib, step, nsteps, self._no_samples)
        return self._state_view

    def advance_with_fractions(self, duration: float, step: float | None = None
                               ) -> tuple[float, float]:
        """Advance by ``duration`` in steps of ``step`` (default: the simulator's ``dt``;
        another step keeps the profile grid), inputs held; returns the fractions of that time
        the bit was stuck and off bottom (switch times located within the steps). Resets the
        statistics (:meth:`reset_statistics`)."""
        step = self.dt if step is None else float(step)
        if not (step > 0 and math.isfinite(step)):
            raise ValueError(f"step: expected a step > 0, found {step!r}")
        nsteps = max(1, round(duration / step))
        self.reset_statistics()
        self._run(step, nsteps, nsteps + 1, np.zeros((1, len(SAMPLE_COLUMNS))), 0, 0)
        if step == self.dt:
            self._steps += nsteps
        else:
            self._odd_time += nsteps * step
        k = self._k
        return (float(self._stats[k.S_STICK] / nsteps), float(self._stats[k.S_BOUNCE] / nsteps))

    def _run(self, step: float, nsteps: int, sample_every: int, samples: np.ndarray,
             first_end: int, last_start: int) -> int:
        return int(self._f.run_packed(self._buf, self._ib, step, nsteps, sample_every, samples,
                                      first_end, last_start))


@dataclass(frozen=True)
class SimulatorSnapshot:
    """A copy of a :class:`DrillStringSimulator`'s packed state and clock."""

    buf: np.ndarray
    ib: np.ndarray
    steps: int
    odd_time: float


@dataclass
class SimulationResult:
    """Time histories of a batch simulation (dimensionless), sampled every ``sample_dt``.

    ``stick_fraction`` and ``bounce_fraction`` are the fractions of the run's time the bit was
    stuck / off bottom (switch times located within the steps); the ``stick`` and ``bounce``
    samples are the mode at each sample. ``extra`` holds ``final_state``, ``sample_every``,
    ``switches`` (mode switches located) and ``capped_steps`` (steps that met the kernel's
    cap of switches per step, whose rest then ran without switch checks; 0 in normal runs). The amplitudes are half the peak-to-peak of
    phi'/omega0 over every step of the first and the last 10 % of the run.
    """

    omega0: float
    v: float
    duration: float
    dt: float
    tau: np.ndarray
    x: np.ndarray
    xd: np.ndarray
    phi: np.ndarray
    phid: np.ndarray
    depth_of_cut: np.ndarray
    stick: np.ndarray
    bounce: np.ndarray
    wob: np.ndarray
    tob: np.ndarray
    stick_fraction: float
    bounce_fraction: float
    amplitude_first: float
    amplitude_last: float
    steps: int = 0
    extra: dict[str, Any] = field(default_factory=dict)

    @property
    def samples(self) -> int:
        return int(self.tau.shape[0])

    def summary(self) -> dict[str, float | int]:
        """The JSON summary of ``rig simulate``."""
        return {
            "duration": self.duration,
            "samples": self.samples,
            "stick_fraction": self.stick_fraction,
            "bounce_fraction": self.bounce_fraction,
            "amplitude_first": self.amplitude_first,
            "amplitude_last": self.amplitude_last,
        }

    def write_csv(self, path: str | Path) -> None:
        """Write the time histories with a header line."""
        cols = ["tau", "x", "xd", "phi", "phid", "depth_of_cut", "stick", "bounce", "wob", "tob"]
        data = np.column_stack([self.tau, self.x, self.xd, self.phi, self.phid,
                                self.depth_of_cut, self.stick, self.bounce, self.wob, self.tob])
        row = ",".join(["%.10g"] * 6 + ["%d", "%d"] + ["%.10g"] * 2) + "\n"
        with open(path, "w", encoding="ascii") as fh:
            fh.write(",".join(cols) + "\n")
            for start in range(0, data.shape[0], 65536):  # one formatting call per block
                block = data[start:start + 65536]
                fh.write((row * block.shape[0]) % tuple(block.ravel().tolist()))


def simulate(
    model: ModelParams,
    omega0: float,
    v: float,
    duration: float,
    dt: float = DEFAULT_DT,
    perturb: float | Sequence[float] = 0.01,
    sample_dt: float | None = None,
    max_samples: int = DEFAULT_MAX_SAMPLES,
    profile_points: int | None = None,
    progress: Callable[[float], None] | None = None,
) -> SimulationResult:
    """Simulate from steady drilling plus ``perturb`` for ``duration`` (dimensionless time).

    Samples are taken every ``sample_dt`` (rounded to whole steps; default: every step, or
    fewer so that at most ``max_samples`` are kept). ``progress(fraction)`` is called between
    chunks of the run.
    """
    if not (duration > 0 and math.isfinite(duration)):
        raise ValueError(f"duration: expected a time > 0, found {duration!r}")
    sim = DrillStringSimulator(model, omega0, v, dt=dt, perturb=perturb,
                               profile_points=profile_points)
    nsteps = max(1, round(duration / dt))
    if sample_dt is None:
        every = max(1, math.ceil(nsteps / max(1, max_samples)))
    else:
        every = max(1, round(sample_dt / dt))
    nsamples = math.ceil(nsteps / every)
    samples = np.empty((nsamples, len(SAMPLE_COLUMNS)))
    window = max(1, nsteps // 10)
    first_end, last_start = window, nsteps - window
    chunks = 1 if progress is None else max(1, min(50, nsteps // 200_000))
    per_chunk = math.ceil(math.ceil(nsteps / chunks) / every) * every
    done = written = 0
    while done < nsteps:
        todo = min(per_chunk, nsteps - done)
        written += sim._run(dt, todo, every, samples[written:], first_end - done,
                            last_start - done)
        done += todo
        if progress is not None:
            progress(done / nsteps)
    sim._steps += nsteps
    st = sim._stats
    k = sim._k
    tau = np.arange(written) * (every * dt)
    s = samples[:written]
    return SimulationResult(
        omega0=float(omega0), v=float(v), duration=nsteps * dt, dt=dt, tau=tau,
        x=s[:, 0], xd=s[:, 1], phi=s[:, 2], phid=s[:, 3], depth_of_cut=s[:, 4],
        stick=s[:, 5].astype(bool), bounce=s[:, 6].astype(bool), wob=s[:, 7], tob=s[:, 8],
        stick_fraction=float(st[k.S_STICK] / nsteps),
        bounce_fraction=float(st[k.S_BOUNCE] / nsteps),
        amplitude_first=float((st[k.S_FIRST_MAX] - st[k.S_FIRST_MIN]) / (2.0 * omega0)),
        amplitude_last=float((st[k.S_LAST_MAX] - st[k.S_LAST_MIN]) / (2.0 * omega0)),
        steps=nsteps,
        extra={"final_state": sim.state.tolist(), "sample_every": every,
               "switches": int(st[k.S_SWITCHES]), "capped_steps": int(st[k.S_CAPPED])},
    )


@dataclass(frozen=True)
class BitRockForces:
    """Reaction of the rock on the bit at one instant (SI units, see the module docstring)."""

    wob_N: float
    tob_Nm: float
    tob_static_max_Nm: float
    total_depth_m: float
    depth_of_cut_m: np.ndarray
    in_contact: bool


class BitRockInteraction:
    """Bottom-hole profile and the cutting / wear-flat friction law in physical units."""

    def __init__(
        self,
        radius_m: float,
        blade_angles_rad: Sequence[float],
        eps_Pa: float,
        xi: float,
        sigma_Pa: float,
        wear_flat_m: float,
        mu: float,
        gamma: float = 1.0,
        profile_points: int = DEFAULT_PROFILE_POINTS,
    ) -> None:
        angles = [float(a) for a in blade_angles_rad]
        if not angles or any(a <= 0 for a in angles) or abs(math.fsum(angles) - 2 * math.pi) > 1e-6:
            raise ValueError(
                f"blade_angles_rad: expected angles > 0 summing to 2 pi, found {angles}")
        for name, val in (("radius_m", radius_m), ("eps_Pa", eps_Pa), ("xi", xi)):
            if not val > 0:
                raise ValueError(f"{name}: expected > 0, found {val!r}")
        for name, val in (("sigma_Pa", sigma_Pa), ("wear_flat_m", wear_flat_m), ("mu", mu),
                          ("gamma", gamma)):
            if not val >= 0:
                raise ValueError(f"{name}: expected >= 0, found {val!r}")
        _check_profile_points(profile_points)
        self._k = _kernel()
        self.radius_m = float(radius_m)
        self.blade_angles_rad = tuple(angles)
        self.eps_Pa = float(eps_Pa)
        self.xi = float(xi)
        self.sigma_Pa = float(sigma_Pa)
        self.wear_flat_m = float(wear_flat_m)
        self.mu = float(mu)
        self.gamma = float(gamma)
        n = len(angles)
        theta = np.zeros(n)
        for j in range(1, n):
            theta[j] = theta[j - 1] - angles[j]
        self._theta = theta
        self._h = 2.0 * math.pi / profile_points
        self._prof_v = np.zeros(profile_points)
        self._prof_s = np.zeros(profile_points)
        self._kidx = np.zeros(n, dtype=np.int64)
        self._old_v = np.zeros(n)
        self._old_s = np.zeros(n)
        self._depths = np.zeros(n)
        self._prev: tuple[float, float, float, float] | None = None
        self.reset()

    @property
    def wear_flat_force_N(self) -> float:
        return self.sigma_Pa * self.radius_m * self.wear_flat_m

    def reset(self, phi_rad: float = 0.0, u_m: float = 0.0, depth_per_rev_m: float = 0.0) -> None:
        """Bottom as left by steady drilling of ``depth_per_rev_m`` up to (phi_rad, u_m).

        With depth 0 the bottom is flat at ``u_m``: the bit just touches it.
        """
        slope = depth_per_rev_m / (2.0 * math.pi)
        self._k.steady_profile(float(u_m), float(phi_rad), slope, self._theta, self._kidx,
                               self._old_v, self._old_s, self._prof_v, self._prof_s, self._h)
        self._prev = (float(phi_rad), 0.0, float(u_m), 0.0)

    def step(self, phi_rad: float, phid_rad_s: float, u_m: float, ud_m_s: float,
             dt_s: float | None = None) -> BitRockForces:
        """Cut what the blades passed since the last call; return the rock's reaction now."""
        k = self._k
        assert self._prev is not None
        pa, pda, ua, uda = self._prev
        if dt_s is None or dt_s <= 0:
            dphi_a = dphi_b = phi_rad - pa
            du_a = du_b = u_m - ua
        else:
            dphi_a, dphi_b = pda * dt_s, phid_rad_s * dt_s
            du_a, du_b = uda * dt_s, ud_m_s * dt_s
        k.update_profile(pa, phi_rad, dphi_a, dphi_b, ua, u_m, du_a, du_b, self._theta,
                         self._kidx, self._old_v, self._old_s, self._prof_v, self._prof_s, self._h)
        self._prev = (float(phi_rad), float(phid_rad_s), float(u_m), float(ud_m_s))
        k.blade_depths(float(u_m), float(phi_rad), self._theta, self._kidx, self._old_v,
                       self._old_s, self._prof_v, self._prof_s, self._h, self._depths)
        positive = self._depths[self._depths > 0.0]
        d = float(positive.sum())
        contact = positive.size > 0
        a, eps = self.radius_m, self.eps_Pa
        wf = self.wear_flat_force_N if (contact and ud_m_s >= 0.0) else 0.0
        t_fr = bitrock.wear_flat_torque(wf, a, self.mu, self.gamma)
        t_static = bitrock.cutting_torque(d, a, eps) + t_fr
        if phid_rad_s > 0.0:
            wob = bitrock.cutting_force(d, a, eps, self.xi) + wf
            tob = t_static
        elif phid_rad_s < 0.0:
            wob = wf
            tob = -t_fr
        else:
            wob = wf
            tob = 0.0
        return BitRockForces(wob_N=wob, tob_Nm=tob, tob_static_max_Nm=t_static,
                             total_depth_m=d, depth_of_cut_m=self._depths.copy(),
                             in_contact=contact)
