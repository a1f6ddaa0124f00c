"""Per-step statistics recomputed from the calibrated raw channels.

A step's averaging window comes, in this order, from the live per-step results
(``/results/steps``: ``window_start_s`` .. ``window_end_s``, device sample time), from the run
events (``step_settled`` .. ``step_done``), or, for a recording without either, from the
plateaus of the commanded speed in the raw MOTOR_CMD frames (the window is the plateau's last
``1 - settle_fraction``). Only the window is taken from the live side; every number is
recomputed here from the frames.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from itertools import pairwise
from typing import Any

import numpy as np
from numpy.typing import NDArray

from rig.analysis.dynamics import stick_slip_severity, whirl_indicators
from rig.analysis.frames import Channels, window
from rig.analysis.spectra import Spectrum, regenerative_check, revolution_spectrum, welch_spectrum
from rig.config.analysis import AnalysisConfig
from rig.values import finite_or_none, rop_m_per_h

Array = NDArray[np.float64]
RAD_S_PER_RPM = 2 * np.pi / 60.0

# Fields of the live results compared with the recomputation (ARCHITECTURE.md).
COMPARED_FIELDS = ("wob_mean_N", "wob_std_N", "tob_mean_Nm", "tob_std_Nm", "top_speed_mean_rpm",
                   "bottom_speed_mean_rpm", "revolutions", "rop_m_per_h")


@dataclass(frozen=True, slots=True)
class StepWindow:
    """Where one step's steady state is averaged, and what the live side said about it."""

    index: int
    start_s: float
    end_s: float
    source: str                     # "results", "events" or "command"
    stack_index: int | None = None
    n_disks: int | None = None
    wob_nominal_N: float | None = None
    speed_cmd_rpm: float | None = None
    live: dict[str, Any] | None = None


@dataclass(slots=True)
class StepAnalysis:
    """Everything recomputed for one step, plus its spectra and windowed signals for figures."""

    window: StepWindow
    stats: dict[str, Any]
    fz_spectrum: Spectrum
    mz_spectrum: Spectrum
    signals: dict[str, Array] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        return dict(self.stats)


def _num(value: Any) -> float | None:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.number)):
        return None
    return finite_or_none(value)


def windows_from_results(results: Iterable[Mapping[str, Any]]) -> list[StepWindow]:
    """Step windows from ``/results/steps`` messages (those with a finite window)."""
    out: list[StepWindow] = []
    for res in results:
        start, end = _num(res.get("window_start_s")), _num(res.get("window_end_s"))
        if start is None or end is None or not end > start:
            continue
        out.append(StepWindow(
            index=len(out), start_s=start, end_s=end, source="results",
            stack_index=res.get("stack_index") if isinstance(res.get("stack_index"), int)
            else None,
            n_disks=res.get("n_disks") if isinstance(res.get("n_disks"), int) else None,
            wob_nominal_N=_num(res.get("wob_nominal_N")),
            speed_cmd_rpm=_num(res.get("speed_cmd_rpm")), live=dict(res)))
    return out


def windows_from_events(events: Iterable[Mapping[str, Any]]) -> list[StepWindow]:
    """Step windows from ``step_settled`` .. ``step_done`` run events."""
    out: list[StepWindow] = []
    settled: Mapping[str, Any] | None = None
    stack_index = n_disks = None
    for ev in events:
        kind = ev.get("kind")
        if kind == "stack_changed":
            stack_index = ev.get("stack_index", stack_index)
            n_disks = ev.get("n_disks", n_disks)
        elif kind == "step_settled":
            settled = ev
        elif kind == "step_done" and settled is not None:
            start, end = _num(settled.get("t_s")), _num(ev.get("t_s"))
            if start is not None and end is not None and end > start:
                out.append(StepWindow(
                    index=len(out), start_s=start, end_s=end, source="events",
                    stack_index=ev.get("stack_index", stack_index),
                    n_disks=ev.get("n_disks", n_disks),
                    wob_nominal_N=_num(ev.get("wob_nominal_N")),
                    speed_cmd_rpm=_num(ev.get("speed_cmd_rpm", settled.get("speed_cmd_rpm")))))
            settled = None
    return out


def windows_from_command(channels: Channels, settle_fraction: float = 0.5,
                         min_duration_s: float = 2.0) -> list[StepWindow]:
    """Step windows from plateaus of the commanded speed (enabled, target > 0)."""
    t, rpm, enable = channels.cmd_t_s, channels.cmd_speed_rpm, channels.cmd_enable
    out: list[StepWindow] = []
    if t.size < 2:
        return out
    active = (enable > 0.5) & (np.abs(rpm) > 0)
    change = np.flatnonzero((np.diff(rpm) != 0) | (np.diff(active) != 0)) + 1
    bounds = np.concatenate([[0], change, [t.size]])
    for i0, i1 in pairwise(bounds):
        if not active[i0]:
            continue
        start, end = float(t[i0]), float(t[i1 - 1])
        if end - start < min_duration_s:
            continue
        out.append(StepWindow(index=len(out), start_s=start + settle_fraction * (end - start),
                              end_s=end, source="command", speed_cmd_rpm=float(rpm[i0])))
    return out


def _mean_std(x: Array) -> tuple[float | None, float | None]:
    if x.size == 0:
        return None, None
    return float(np.mean(x)), float(np.std(x))       # ddof=0 like the TOB runner


def _rate(t: Array) -> float:
    return float((t.size - 1) / (t[-1] - t[0])) if t.size > 1 and t[-1] > t[0] else float("nan")


def analyze_step(win: StepWindow, ch: Channels, n_blades: int,
                 config: AnalysisConfig) -> StepAnalysis:
    """Recompute the statistics, spectra, regenerative index, stick-slip and whirl of a step."""
    t_dyn, fz, mz = window(ch.dyn_t_s, ch.fz_N, ch.mz_Nm, start_s=win.start_s, end_s=win.end_s)
    t_bot, w_bot, a_bot = window(ch.bottom_t_s, ch.bottom_speed_rad_s, ch.bottom_angle_rad,
                                 start_s=win.start_s, end_s=win.end_s)
    _, w_top = window(ch.top_t_s, ch.top_speed_rad_s, start_s=win.start_s, end_s=win.end_s)
    t_ed, ex, ey = window(ch.eddy_t_s, ch.eddy_x_m, ch.eddy_y_m, start_s=win.start_s,
                          end_s=win.end_s)
    t_lv, pos = window(ch.lvdt_t_s, ch.lvdt_position_m, start_s=win.start_s, end_s=win.end_s)

    wob_mean, wob_std = _mean_std(fz)
    tob_mean, tob_std = _mean_std(mz)
    bot_mean = float(np.mean(w_bot)) if w_bot.size else None
    top_mean = float(np.mean(w_top)) if w_top.size else None
    revolutions = float((a_bot[-1] - a_bot[0]) / (2 * np.pi)) if a_bot.size > 1 else None
    rop = finite_or_none(rop_m_per_h(t_lv, pos))
    f_rot = (bot_mean if bot_mean is not None else 0.0) / (2 * np.pi)
    fs_dyn = _rate(t_dyn)
    fz_spec = welch_spectrum(fz, fs_dyn, f_rot, config.spectra) if fz.size else \
        welch_spectrum(np.zeros(0), 1.0, f_rot, config.spectra)
    mz_spec = welch_spectrum(mz, fs_dyn, f_rot, config.spectra) if mz.size else \
        welch_spectrum(np.zeros(0), 1.0, f_rot, config.spectra)
    regen = regenerative_check(fz_spec, mz_spec, f_rot, n_blades, config.regenerative)
    if regen.index_dB is None and config.regenerative.harmonic_fallback and revolutions \
            and revolutions >= 0.95 and fz.size and mz.size:
        # too short for Welch averaging: one periodogram over the whole turns of the window
        fz_spec, mz_spec = revolution_spectrum(fz, fs_dyn), revolution_spectrum(mz, fs_dyn)
        regen = regenerative_check(fz_spec, mz_spec, f_rot, n_blades, config.regenerative,
                                   harmonic=True)
    stick = stick_slip_severity(w_bot, _rate(t_bot), config.stick_slip.smoothing_s,
                                config.stick_slip.threshold)
    whirl = whirl_indicators(ex, ey, _rate(t_ed), bot_mean or 0.0, config.whirl.min_radius_m,
                             config.whirl.min_coherence, config.whirl.orbit_sign,
                             config.whirl.blocks_per_revolution,
                             config.whirl.synchronous_tolerance)
    stats: dict[str, Any] = {
        "step": win.index,
        "window_source": win.source,
        "window_start_s": win.start_s,
        "window_end_s": win.end_s,
        "stack_index": win.stack_index,
        "n_disks": win.n_disks,
        "wob_nominal_N": win.wob_nominal_N,
        "speed_cmd_rpm": win.speed_cmd_rpm,
        "tripped": bool(win.live.get("tripped")) if win.live is not None else None,
        "n_samples_dyn": int(fz.size),
        "wob_mean_N": wob_mean,
        "wob_std_N": wob_std,
        "tob_mean_Nm": tob_mean,
        "tob_std_Nm": tob_std,
        "top_speed_mean_rpm": top_mean / RAD_S_PER_RPM if top_mean is not None else None,
        "bottom_speed_mean_rpm": bot_mean / RAD_S_PER_RPM if bot_mean is not None else None,
        "bottom_speed_mean_rad_s": bot_mean,
        "revolutions": revolutions,
        "rop_m_per_h": rop,
        "f_rot_Hz": f_rot,
        "spectral_resolution_Hz": fz_spec.resolution_Hz if fz_spec.nperseg else None,
        "welch_segments": fz_spec.n_segments,
        "regenerative": regen.to_dict(),
        "regenerative_index_dB": regen.index_dB,
        "regenerative_flagged": regen.flagged,
        "regenerative_method": regen.method,
        "stick_slip_severity": stick.severity,
        "stick_slip": stick.stick_slip,
        "whirl": whirl.to_dict(),
        "whirl_direction": whirl.direction,
        "whirl_synchronous": whirl.synchronous,
        "orbit_radius_mean_m": whirl.radius_mean_m if np.isfinite(whirl.radius_mean_m) else None,
    }
    stats["live_difference"] = compare_with_live(stats, win.live)
    signals = {"t_dyn": t_dyn, "fz": fz, "mz": mz, "t_bot": t_bot, "w_bot": w_bot,
               "t_eddy": t_ed, "x": ex, "y": ey}
    return StepAnalysis(win, stats, fz_spec, mz_spec, signals)


def compare_with_live(stats: Mapping[str, Any],
                      live: Mapping[str, Any] | None) -> dict[str, Any] | None:
    """``recomputed - live`` (and relative) for every compared field both sides have."""
    if live is None:
        return None
    out: dict[str, Any] = {}
    for name in COMPARED_FIELDS:
        mine, theirs = _num(stats.get(name)), _num(live.get(name))
        if mine is None or theirs is None:
            continue
        diff = mine - theirs
        out[name] = {"recomputed": mine, "live": theirs, "difference": diff,
                     "relative": diff / abs(theirs) if theirs != 0 else None}
    for name in ("stick_slip",):
        if name in live:
            out[name] = {"recomputed": stats.get(name), "live": live.get(name)}
    return out
