"""Speed of ``rig simulate`` / ``DrillStringSimulator`` against jitcdde, at matched accuracy.

    .venv/bin/python bench/bench_simulate.py [--long-duration 20000] [--rig-seconds 20]

Case: the seed's smooth point (omega0, v) = (7.336, 0.6417), Table 1 parameters, 4 uniform
blades, steady drilling with the string twisted by 0.0734 rad at tau = 0 (the top turned on by
that angle; phi' then oscillates by about 1 % and decays).

(a) Long run, T = 20000, whole process with start-up included: ``rig simulate`` run as a
    user runs it (a subprocess, wall time; the kernel compiled, as from the second run on;
    the first run, which compiles it, is shown too)
    against a jitcdde script in a subprocess (symbolic set-up, C compilation, integration),
    and against jitcdde loading a module compiled beforehand (its best case).
(b) Rig loop: advanced in steps of 1 ms of rig time (dimensionless 1e-3 omega_t), the top
    speed input changing between the steps, in one process, both codes stepped the same way.

jitcdde needs a maximum delay and an explicit delay, so it integrates the smooth-regime form
of the model: the blade delays tau_i are extra states with tau_i' = 1 - phi'(t)/phi'(t - tau_i)
(the derivative of Phi(t) - Phi(t - tau_i) = alpha_i), all switches on (no stick, no bounce,
which holds on this case). Accuracy: each run's maximum error of phi'/omega0 against a
converged reference (our simulator at a 10 times smaller step, checked against jitcdde at
tight tolerance). Prints a table; writes only temporary files.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

OMEGA0, V = 7.336, 0.6417
TWIST = 0.0734  # rad: the top turned by this at tau = 0 (phi' then swings by about 1 %)
PERTURB = (0.0, 0.0, 0.0, 0.0, TWIST)
SAMPLE_DT = 0.5  # time between the samples compared (long run)


def _model():  # type: ignore[no-untyped-def]
    from rig.config.model import load_model

    return load_model().dimensionless()


# ------------------------------------------------------------------ jitcdde
def jitcdde_system(model, omega0: float, v: float):  # type: ignore[no-untyped-def]
    """The smooth-regime model for jitcdde: (equations, control parameter symbols)."""
    import symengine
    from jitcdde import t, y

    n = model.n
    top_speed, load, top_v = symengine.symbols("top_speed load top_v")
    x, xd, phi, phid, th_top, x_top = (y(i) for i in range(6))
    depth = sum(x - y(0, t - y(6 + i)) for i in range(n))
    b, z, k = model.beta, model.zeta, model.kappa
    eqs = [
        xd,
        load - b * b * (x - x_top) - 2 * z * b * xd - model.psi * depth - model.wear_flat_force,
        phid,
        (th_top - phi) - 2 * k * phid - depth - model.wear_flat_torque,
        top_speed,
        top_v,
    ]
    eqs += [1 - phid / y(3, t - y(6 + i)) for i in range(n)]
    return eqs, (top_speed, load, top_v)


def jitcdde_integrator(model, omega0: float, v: float, module: str | None = None,
                       atol: float = 1e-10, rtol: float = 1e-5):  # type: ignore[no-untyped-def]
    """A ready jitcdde at steady drilling plus the kick (compiled now, or loaded from module)."""
    from jitcdde import jitcdde

    n = model.n
    pars = None
    if module is None:
        eqs, pars = jitcdde_system(model, omega0, v)
        dde = jitcdde(eqs, max_delay=1.0, control_pars=pars, verbose=False)
        dde.compile_C(simplify=False)
    else:
        import symengine

        pars = symengine.symbols("top_speed load top_v")
        dde = jitcdde(n=6 + n, max_delay=1.0, control_pars=pars, module_location=module,
                      verbose=False)
    v0 = v * omega0
    x_s = -2.0 * model.zeta * v0 / model.beta
    phi_s = -(2.0 * model.kappa * omega0 + model.steady_torque(v))
    taus = [a / omega0 for a in model.blade_angles_rad]
    for tp in (-1.5, -1.0, -0.5, -1e-6):
        dde.add_past_point(tp, [x_s + v0 * tp, v0, phi_s + omega0 * tp, omega0, omega0 * tp,
                                v0 * tp] + taus, [v0, 0.0, omega0, 0.0, omega0, v0] + [0.0] * n)
    dde.add_past_point(0.0, [x_s, v0, phi_s, omega0, TWIST, 0.0] + taus,
                       [v0, 0.0, omega0, 0.0, omega0, v0] + [0.0] * n)
    dde.set_parameters(omega0, model.steady_load(v), v0)
    dde.set_integration_parameters(atol=atol, rtol=rtol)
    dde.initial_discontinuities_handled = True  # the kick is resolved by the step control
    return dde


def jitcdde_long_child(duration: float, module: str | None, out: str, atol: float,
                       rtol: float) -> None:
    """Subprocess body: a user's jitcdde script for the long run (set-up included)."""
    model = _model()
    dde = jitcdde_integrator(model, OMEGA0, V, module=module, atol=atol, rtol=rtol)
    times = np.arange(0.0, duration + 1e-9, SAMPLE_DT)
    phid = np.empty(times.shape)
    phid[0] = OMEGA0
    for i in range(1, times.size):
        phid[i] = dde.integrate(times[i])[3]
    np.save(out, phid)


def build_jitcdde_module(model, directory: str) -> str:  # type: ignore[no-untyped-def]
    from jitcdde import jitcdde

    eqs, pars = jitcdde_system(model, OMEGA0, V)
    dde = jitcdde(eqs, max_delay=1.0, control_pars=pars, verbose=False)
    dde.compile_C(simplify=False)  # simplify=True would need sympy
    # save_compiled() recompiles with the default (simplifying) settings: copy the module
    import shutil

    from jitcxde_common.modules import add_suffix, get_module_path

    source = get_module_path(dde._modulename, dde._tmpfile())
    destination = os.path.join(directory, add_suffix(dde._modulename))
    shutil.copy(source, destination)
    return destination


# ------------------------------------------------------------------- ours
def reference_long(model, duration: float, dt: float) -> np.ndarray:  # type: ignore[no-untyped-def]
    from sim.model.simulate import simulate

    r = simulate(model, OMEGA0, V, duration, dt=dt, perturb=PERTURB, sample_dt=SAMPLE_DT)
    return r.phid


def _timed(cmd: list[str], env: dict[str, str] | None = None) -> tuple[float, float]:
    """Run a command; (wall seconds, CPU seconds of it and its children)."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                   env=env)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return wall, cpu


def best_of(repeats: int, cmd: list[str], env: dict[str, str] | None = None) -> tuple[float, float]:
    """Fastest of ``repeats`` runs (the machine is shared: take the least disturbed)."""
    return min(_timed(cmd, env) for _ in range(repeats))


def rig_simulate_cmd(duration: float, dt: float, out: str) -> list[str]:
    # dt must divide SAMPLE_DT, or the samples fall at other times than the reference's
    """``rig simulate`` as a user types it."""
    rig = str(Path(sys.executable).with_name("rig"))
    return [rig, "simulate", "--omega0", str(OMEGA0), "--v", str(V), "--duration", str(duration),
            "--dt", str(dt), "--twist", str(TWIST), "--sample-dt", str(SAMPLE_DT),
            "--out", out, "--force", "--json"]


def child_cmd(args: list[str]) -> list[str]:
    return [sys.executable, __file__, *args]


def _err(phid: np.ndarray, ref: np.ndarray) -> float:
    m = min(phid.size, ref.size)
    return float(np.max(np.abs(phid[:m] - ref[:m])) / OMEGA0)


# ----------------------------------------------------------- stepped (rig loop)
def top_speed_input(k: int, steps_per_second: int) -> float:
    """Top speed for rig step k: a slow 2 % modulation (0.1 Hz of rig time)."""
    return OMEGA0 * (1.0 + 0.02 * math.sin(2 * math.pi * 0.1 * k / steps_per_second))


def stepped_ours(model, nsteps: int, step: float, dt: float):  # type: ignore[no-untyped-def]
    from sim.model.simulate import DrillStringSimulator

    sim = DrillStringSimulator(model, OMEGA0, V, dt=dt, perturb=PERTURB)
    sim.advance(step, top_speed=top_speed_input(0, 1000))  # first call outside the clock
    out = np.empty(nsteps)
    t0, c0 = time.perf_counter(), time.process_time()
    for k in range(1, nsteps + 1):
        out[k - 1] = sim.advance(step, top_speed=top_speed_input(k, 1000))[3]
    return time.perf_counter() - t0, time.process_time() - c0, out


def stepped_jitcdde(model, nsteps: int, step: float, module: str, atol: float, rtol: float,
                    max_step: float | None = None):  # type: ignore[no-untyped-def]
    dde = jitcdde_integrator(model, OMEGA0, V, module=module, atol=atol, rtol=rtol)
    if max_step is not None:
        dde.set_integration_parameters(atol=atol, rtol=rtol, first_step=max_step,
                                       max_step=max_step)
    load, v0 = model.steady_load(V), V * OMEGA0
    dde.set_parameters(top_speed_input(0, 1000), load, v0)
    dde.integrate(step)
    out = np.empty(nsteps)
    t0, c0 = time.perf_counter(), time.process_time()
    for k in range(1, nsteps + 1):
        dde.set_parameters(top_speed_input(k, 1000), load, v0)
        out[k - 1] = dde.integrate((k + 1) * step)[3]
    return time.perf_counter() - t0, time.process_time() - c0, out


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--long-duration", type=float, default=20000.0)
    parser.add_argument("--rig-seconds", type=float, default=20.0)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--child", nargs="*", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child is not None:
        duration, module, out, atol, rtol = args.child
        jitcdde_long_child(float(duration), None if module == "-" else module, out,
                           float(atol), float(rtol))
        return 0

    from rig.config.model import load_model

    physical = load_model()
    model = physical.dimensionless()
    T = args.long_duration
    reps = args.repeats
    rows: list[tuple[str, str, float, float, float]] = []
    with tempfile.TemporaryDirectory() as tmp:
        print(f"case (omega0, v) = ({OMEGA0}, {V}), twist {TWIST} rad, T = {T:g}", flush=True)
        t0 = time.perf_counter()
        ref = reference_long(model, T, 0.0005)
        print(f"reference: ours at dt = 0.0005 ({time.perf_counter() - t0:.1f} s)", flush=True)
        tight = os.path.join(tmp, "tight.npy")
        _timed(child_cmd(["--child", str(min(T, 2000.0)), "-", tight, "1e-12", "1e-10"]))
        ref_check = _err(np.load(tight), ref)
        print(f"reference vs jitcdde (atol 1e-12, rtol 1e-10) over T <= 2000: {ref_check:.2e}",
              flush=True)

        # (a) long run, whole process
        csv = os.path.join(tmp, "ours.csv")
        cold_env = dict(os.environ, NUMBA_CACHE_DIR=os.path.join(tmp, "numba-cold"))
        wall, cpu = _timed(rig_simulate_cmd(T, 1 / 24, csv), env=cold_env)
        rows.append(("(a) long run", "rig simulate --dt 1/24, first run (compiles)", wall, cpu,
                     _err(np.loadtxt(csv, delimiter=",", skiprows=1, usecols=4), ref)))
        _timed(rig_simulate_cmd(10.0, 0.02, csv))  # warm the numba cache (as any second run)
        for dt in (0.1, 1 / 24):
            wall, cpu = best_of(reps, rig_simulate_cmd(T, dt, csv))
            phid = np.loadtxt(csv, delimiter=",", skiprows=1, usecols=4)
            rows.append(("(a) long run", f"rig simulate --dt {dt:.4g}", wall, cpu, _err(phid, ref)))
        out = os.path.join(tmp, "j.npy")
        for atol, rtol in (("1e-10", "1e-5"), ("1e-12", "1e-10")):
            wall, cpu = best_of(reps, child_cmd(["--child", str(T), "-", out, atol, rtol]))
            rows.append(("(a) long run", f"jitcdde compile+run atol {atol} rtol {rtol}", wall,
                         cpu, _err(np.load(out), ref)))
        module = build_jitcdde_module(model, tmp)
        for atol, rtol in (("1e-10", "1e-5"), ("1e-12", "1e-10")):
            wall, cpu = best_of(reps, child_cmd(["--child", str(T), module, out, atol, rtol]))
            rows.append(("(a) long run", f"jitcdde precompiled atol {atol} rtol {rtol}", wall,
                         cpu, _err(np.load(out), ref)))

        # (b) rig loop
        step = 1e-3 * physical.omega_t
        nsteps = round(args.rig_seconds * 1000)
        _, _, ref_b = stepped_ours(model, nsteps, step, step / 20)
        runs_b = [("DrillStringSimulator (1 RK4 step per call)",
                   lambda: stepped_ours(model, nsteps, step, 0.005))]
        for atol, rtol in ((1e-10, 1e-5), (1e-12, 1e-10)):
            runs_b.append((f"jitcdde atol {atol:g} rtol {rtol:g}",
                           lambda a=atol, r=rtol: stepped_jitcdde(model, nsteps, step, module,
                                                                  a, r)))
        runs_b.append(("jitcdde atol 1e-12 rtol 1e-10 max_step 1 ms",
                       lambda: stepped_jitcdde(model, nsteps, step, module, 1e-12, 1e-10, step)))
        for name, fn in runs_b:
            best = min((fn() for _ in range(reps)), key=lambda r: r[0])
            rows.append(("(b) 1 ms steps", name, best[0], best[1], _err(best[2], ref_b)))

    print(f"\n(a): whole process (start-up included), best of {reps}; "
          f"CPU = user + system of the process and its children")
    print(f"(b): {nsteps} steps of 1 ms rig time = {step:.5f} dimensionless, top speed changed "
          f"before every step; reference ours at step/20; in-process, best of {reps}")
    print(f"{'part':15} {'run':46} {'wall s':>8} {'CPU s':>8} {'max err phi_dot/omega0':>23}")
    for part, name, wall, cpu, err in rows:
        print(f"{part:15} {name:46} {wall:8.3f} {cpu:8.3f} {err:23.2e}")
    print(json.dumps({"rows": rows, "reference_check": ref_check}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
