"""``rig analyze``: a recording to per-step statistics, TOB fits, spectra, the regenerative
check, stick-slip and whirl indicators, and figures.

Everything per step is recomputed from the raw frames (``/can/raw``), decoded with the DBC and
the calibration attached to the recording (else the repository's ``config/``), independently
of the drivers and of the live results; the live results (``/results/steps``) only give the
averaging windows and are compared field by field.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from rig.analysis.frames import ANALYSED_MESSAGES, Channels, FrameCollector, frames_to_channels
from rig.analysis.steps import (
    StepAnalysis,
    StepWindow,
    analyze_step,
    windows_from_command,
    windows_from_events,
    windows_from_results,
)
from rig.analysis.tob_formfree import form_free_characteristic
from rig.analysis.tob_models import TobFit, fit_tob_model
from rig.config.analysis import AnalysisConfig, load_analysis_config
from rig.config.paths import CONFIG_DIR as REPO_CONFIG
from rig.errors import ConfigError, RecordingError
from rig.values import json_safe

DEFAULT_N_BLADES = 5          # the rig's drag bit (seed, Section 3.2 and Fig. 6)

#: progress callback: (phase, done, total)
Progress = Callable[[str, int, int], None]


@dataclass(frozen=True, slots=True)
class BitGeometry:
    """How many blades the bit has, and where that number came from."""

    n_blades: int
    blade_angles_deg: tuple[float, ...] | None
    source: str


def _find_blades(node: Any) -> tuple[int | None, tuple[float, ...] | None]:
    """Search a parsed YAML/JSON tree for ``blade_angles_deg`` or a blade count."""
    if isinstance(node, Mapping):
        for key in ("blade_angles_deg", "blade_spacing_deg"):
            angles = node.get(key)
            if isinstance(angles, (list, tuple)) and angles and \
                    all(isinstance(a, (int, float)) for a in angles):
                return len(angles), tuple(float(a) for a in angles)
        for key in ("n_blades", "blades"):
            n = node.get(key)
            if isinstance(n, int) and not isinstance(n, bool) and n > 0:
                return n, None
            if isinstance(n, str) and n.strip().isdigit():
                return int(n), None
        for value in node.values():
            found = _find_blades(value)
            if found[0] is not None:
                return found
    elif isinstance(node, list):
        for value in node:
            found = _find_blades(value)
            if found[0] is not None:
                return found
    return None, None


def bit_geometry(metadata: Mapping[str, Mapping[str, str]],
                 attachments: Mapping[str, bytes]) -> BitGeometry:
    """Number of blades: from the metadata, else a YAML attachment (sim config), else the
    repository's ``config/sim.yaml``, else the rig's 5-blade bit."""
    from rig.config.loader import parse_yaml

    for name, record in metadata.items():
        parsed: dict[str, Any] = {}
        for key, value in record.items():
            try:
                parsed[key] = json.loads(value)
            except (TypeError, ValueError):
                parsed[key] = value
        n, angles = _find_blades(parsed)
        if n is not None:
            return BitGeometry(n, angles, f"recording metadata '{name}'")
    candidates: list[tuple[str, bytes]] = sorted(
        ((k, v) for k, v in attachments.items() if k.endswith((".yaml", ".yml"))),
        key=lambda kv: (0 if "sim" in kv[0] else 1, kv[0]))
    for local in (REPO_CONFIG / "sim.yaml",):
        if local.is_file():
            candidates.append((str(local), local.read_bytes()))
    for name, data in candidates:
        try:
            doc = parse_yaml(data, name).data
        except ConfigError:
            continue
        n, angles = _find_blades(doc)
        if n is not None:
            where = f"attachment '{name}'" if name in attachments else name
            return BitGeometry(n, angles, where)
    return BitGeometry(DEFAULT_N_BLADES, None, "default (the rig's 5-blade bit)")


def _load_dbc_and_rig(attachments: Mapping[str, bytes],
                      warnings: list[str] | None = None) -> tuple[Any, dict[str, Any], str]:
    """The DBC and the rig config as used by the recording (attachments), else the repo's;
    each file taken from the repo instead is said in one line appended to ``warnings``."""
    import cantools

    from rig.config.loader import parse_yaml, read_yaml
    from rig.config.rig import load_dbc

    dbc = None
    sources = []
    for name, data in attachments.items():
        if name.endswith(".dbc"):
            try:
                dbc = cantools.database.load_string(data.decode("utf-8", "replace"),
                                                    database_format="dbc", strict=True)
            except Exception as err:  # cantools raises several unrelated types
                raise ConfigError(f"attachment {name}", "(DBC)", "a valid DBC",
                                  str(err).splitlines()[0] if str(err) else type(err).__name__
                                  ) from err
            sources.append(f"DBC from attachment '{name}'")
            break
    if dbc is None:
        dbc = load_dbc(REPO_CONFIG / "aberdeen.dbc")
        sources.append(f"DBC {REPO_CONFIG / 'aberdeen.dbc'}")
        if warnings is not None:
            warnings.append(f"the recording has no attached DBC; decoding with "
                            f"{REPO_CONFIG / 'aberdeen.dbc'} instead")
    rig_raw = None
    for name, data in attachments.items():
        if Path(name).name == "rig.yaml":
            rig_raw = parse_yaml(data, f"attachment {name}").data
            sources.append(f"calibration from attachment '{name}'")
            break
    if not isinstance(rig_raw, Mapping):
        rig_raw = read_yaml(REPO_CONFIG / "rig.yaml").data
        sources.append(f"calibration from {REPO_CONFIG / 'rig.yaml'}")
        if warnings is not None:
            warnings.append(f"the recording has no attached rig.yaml; calibrating with "
                            f"{REPO_CONFIG / 'rig.yaml'} instead")
    return dbc, dict(rig_raw), "; ".join(sources)


def read_channels(reader: Any, dbc: Any, rig_raw: Mapping[str, Any],
                  progress: Progress | None = None) -> Channels:
    """Collect the raw frames of the recording and decode them into calibrated channels."""
    if not reader.has_frames():
        raise RecordingError(f"{reader.path}: no /can/raw channel: nothing to recompute from")
    names = {m.name for m in dbc.messages}
    ids = {dbc.get_message_by_name(n).frame_id for n in ANALYSED_MESSAGES if n in names}
    collector = FrameCollector(ids)
    from rig.recording.reader import RAW_TOPIC

    total = max(1, reader.channels[RAW_TOPIC].messages)
    for i, batch in enumerate(reader.frame_batches()):
        collector.add_batch(batch)
        if progress is not None and i % 16 == 0:
            progress("reading frames", i + 1, total)
    if progress is not None:
        progress("reading frames", total, total)
    return frames_to_channels(collector.arrays(), dbc, rig_raw, "rig.yaml (calibration)")


def load_channels(path: str | Path) -> tuple[Channels, BitGeometry, list[StepWindow]]:
    """The calibrated channels of a recording, its bit and its step windows (for callers
    that choose their own windows, e.g. sliding windows over one long step)."""
    from rig.recording.reader import open_recording

    with open_recording(path) as reader:
        attachments = reader.attachments()
        dbc, rig_raw, _ = _load_dbc_and_rig(attachments)
        bit = bit_geometry(reader.metadata(), attachments)
        channels = read_channels(reader, dbc, rig_raw)
        return channels, bit, step_windows(reader, channels)


def step_windows(reader: Any, channels: Channels) -> list[StepWindow]:
    """Windows from the live results, else the run events, else the commanded speed."""
    from rig.recording.reader import EVENTS_TOPIC, STEPS_TOPIC

    if STEPS_TOPIC in reader.channels:
        wins = windows_from_results(m for _, m in reader.messages(STEPS_TOPIC))
        if wins:
            return wins
    if EVENTS_TOPIC in reader.channels:
        wins = windows_from_events(m for _, m in reader.messages(EVENTS_TOPIC))
        if wins:
            return wins
    return windows_from_command(channels)


def group_by_wob(steps: Sequence[Mapping[str, Any]], gap_N: float) -> dict[str, list[int]]:
    """Steps grouped by WOB: by stack index when known, else by mean WOB (gap ``gap_N``)."""
    groups: dict[str, list[int]] = {}
    if steps and all(s.get("stack_index") is not None for s in steps):
        for i, s in enumerate(steps):
            groups.setdefault(f"stack_{s['stack_index']}", []).append(i)
        return groups
    usable = [(s["wob_mean_N"], i) for i, s in enumerate(steps) if s.get("wob_mean_N") is not None]
    usable.sort()
    current: list[int] = []
    last = None
    for wob, i in usable:
        if last is not None and wob - last > gap_N:
            groups[f"wob_{len(groups)}"] = current
            current = []
        current.append(i)
        last = wob
    if current:
        groups[f"wob_{len(groups)}"] = current
    return groups


def _point_ok(s: Mapping[str, Any], speed_key: str) -> bool:
    return s.get(speed_key) is not None and s.get("tob_mean_Nm") is not None and \
        not s.get("tripped")


def _form_free(w: np.ndarray, t: np.ndarray, wob: np.ndarray, fit: TobFit | None,
               settings: Any) -> dict[str, Any] | None:
    """The group's characteristic without an assumed form (``tob_formfree``), and how far the
    named model's fit lies from its per-speed means."""
    char = form_free_characteristic(w, t)
    if char is None:
        return None
    out = char.to_dict()
    if fit is not None and fit.success:
        level = float(np.nanmean(wob)) if np.isfinite(wob).any() else 0.0
        pred = fit.predict(char.speed_rad_s, level, settings.constants)
        out["fit_max_deviation_Nm"] = float(np.max(np.abs(pred - np.array(char.tob_mean_Nm))))
    return out


def fit_groups(steps: Sequence[Mapping[str, Any]], config: AnalysisConfig
               ) -> tuple[dict[str, dict[str, Any]], dict[str, TobFit | None]]:
    """Fit the configured TOB model to each WOB group (bottom or top speed in rad/s)."""
    settings = config.tob_fit
    speed_key = "bottom_speed_mean_rad_s" if settings.speed == "bottom" else "top_speed_mean_rpm"
    out: dict[str, dict[str, Any]] = {}
    fits: dict[str, TobFit | None] = {}
    for key, members in group_by_wob(steps, settings.wob_group_gap_N).items():
        pts = [steps[i] for i in members if _point_ok(steps[i], speed_key)]
        w = np.array([p[speed_key] for p in pts], dtype=float)
        if settings.speed == "top":
            w = w * 2 * math.pi / 60.0
        t = np.array([p["tob_mean_Nm"] for p in pts], dtype=float)
        wob = np.array([p["wob_mean_N"] if p.get("wob_mean_N") is not None else np.nan
                        for p in pts], dtype=float)
        entry: dict[str, Any] = {
            "steps": [p["step"] for p in pts],
            "wob_mean_N": float(np.nanmean(wob)) if wob.size else None,
            "n_disks": pts[0].get("n_disks") if pts else None,
            "speed": settings.speed,
        }
        chosen = None
        for candidate in (settings, settings.fallback):
            if candidate is not None and \
                    len(pts) >= max(candidate.min_points, len(candidate.parameters) + 1):
                chosen = candidate
                break
        if chosen is None:
            need = max(settings.min_points, len(settings.parameters) + 1)
            entry.update(model=settings.model, success=False,
                         message=f"{len(pts)} usable steps, need {need} (more than the "
                                 f"{len(settings.parameters)} parameters)")
            fits[key] = None
        else:
            fit = fit_tob_model(chosen.model, w, t, chosen.parameters, wob_N=wob,
                                constants=chosen.constants)
            entry.update(fit.to_dict())
            entry["fallback"] = chosen is not settings
            fits[key] = fit
        entry["form_free"] = _form_free(w, t, wob, fits.get(key), chosen)
        out[key] = entry
    return out, fits


@dataclass(slots=True)
class AnalysisReport:
    """What ``rig analyze --json`` prints (plus the step objects for callers)."""

    recording: str
    steps: list[dict[str, Any]]
    fits: dict[str, dict[str, Any]]
    regenerative: dict[str, Any]
    figures: list[str]
    sources: dict[str, Any]
    step_analyses: list[StepAnalysis] = field(default_factory=list, repr=False)

    def to_dict(self) -> dict[str, Any]:
        return {"recording": self.recording, "steps": self.steps, "fits": self.fits,
                "regenerative": self.regenerative, "figures": self.figures,
                "sources": self.sources}


def analyze_recording(path: str | Path, out_dir: str | Path | None = None,
                      config: AnalysisConfig | None = None, n_blades: int | None = None,
                      figures: bool = True, progress: Progress | None = None) -> AnalysisReport:
    """Analyse one recording (see the module doc). Figures go to ``out_dir`` (default: beside
    the recording, ``<name>.analysis/``)."""
    from rig.recording.reader import open_recording

    config = config or load_analysis_config()
    path = Path(path)
    with open_recording(path) as reader:
        metadata = reader.metadata()
        attachments = reader.attachments()
        warnings: list[str] = []
        dbc, rig_raw, cal_source = _load_dbc_and_rig(attachments, warnings)
        bit = bit_geometry(metadata, attachments)
        if n_blades is not None:
            bit = BitGeometry(n_blades, None, "command line")
        channels = read_channels(reader, dbc, rig_raw, progress)
        windows = step_windows(reader, channels)
    if not windows:
        raise RecordingError(f"{path}: no steps found (no /results/steps, no step events and "
                             "no commanded-speed plateaus)")
    analyses = []
    for i, win in enumerate(windows):
        analyses.append(analyze_step(win, channels, bit.n_blades, config))
        if progress is not None:
            progress("analysing steps", i + 1, len(windows))
    steps = [json_safe(a.stats) for a in analyses]
    fits_json, fits = fit_groups(steps, config)
    indices = [s["regenerative_index_dB"] for s in steps if s["regenerative_index_dB"] is not None]
    regenerative = {
        "n_blades": bit.n_blades,
        "blade_angles_deg": list(bit.blade_angles_deg) if bit.blade_angles_deg else None,
        "n_blades_source": bit.source,
        "threshold_dB": config.regenerative.threshold_dB,
        "false_alarm": config.regenerative.false_alarm,
        "max_index": max(indices) if indices else None,
        "median_index": float(np.median(indices)) if indices else None,
        "steps_resolved": sum(1 for s in steps if s["regenerative_index_dB"] is not None),
        "steps_flagged": [s["step"] for s in steps if s["regenerative_flagged"]],
    }
    figure_paths: list[str] = []
    if figures:
        figure_paths = write_figures(path, out_dir, steps, analyses, fits, config, bit.n_blades,
                                     progress)
    sources = {"calibration": cal_source, "windows": windows[0].source,
               "frames_decoded": channels.frames_used, "analysis_config": config.source,
               "tob_model": config.tob_fit.model, "warnings": warnings}
    return AnalysisReport(str(path), steps, json_safe(fits_json), json_safe(regenerative),
                          figure_paths, sources, analyses)


def default_out_dir(path: Path) -> Path:
    return path.with_name(path.stem + ".analysis")


def write_figures(path: Path, out_dir: str | Path | None, steps: Sequence[Mapping[str, Any]],
                  analyses: Sequence[StepAnalysis], fits: Mapping[str, TobFit | None],
                  config: AnalysisConfig, n_blades: int,
                  progress: Progress | None = None) -> list[str]:
    """All figures of a report; returns their paths."""
    from rig.analysis import figures as fig

    out = Path(out_dir) if out_dir is not None else default_out_dir(path)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise RecordingError(f"{out}: cannot create the output folder ({err.strerror})") from err
    dpi = config.figures.dpi
    groups = {key: [steps[i] for i in idx]
              for key, idx in group_by_wob(steps, config.tob_fit.wob_group_gap_N).items()}
    groups = {k: [p for p in v if p.get("bottom_speed_mean_rpm") is not None
                  and p.get("tob_mean_Nm") is not None] for k, v in groups.items()}
    paths = [fig.tob_curves_figure(groups, fits, config.tob_fit.constants,
                                   out / "tob_curves.png", dpi)]
    paths.append(fig.regenerative_figure(steps, config.regenerative.threshold_dB, n_blades,
                                         out / "regenerative_index.png", dpi))
    paths.append(fig.orbit_figure(analyses, out / "orbit.png", dpi))
    if config.figures.steps:
        step_dir = out / "steps"
        step_dir.mkdir(exist_ok=True)
        for i, a in enumerate(analyses):
            paths.append(fig.step_figure(a, n_blades, step_dir / f"step_{i:03d}.png", dpi))
            if progress is not None:
                progress("drawing figures", i + 1, len(analyses))
    return [str(p) for p in paths]


def summary_lines(report: AnalysisReport) -> Iterable[str]:
    """A short human-readable summary of a report."""
    reg = report.regenerative
    yield f"{report.recording}: {len(report.steps)} steps (windows from " \
          f"{report.sources['windows']}), {report.sources['frames_decoded']} frames decoded"
    yield f"{'step':>4} {'WOB kN':>7} {'rpm':>7} {'TOB Nm':>7} {'dTOB':>7} {'idx dB':>7} " \
          f"{'ss sev':>6} whirl"
    for s in report.steps:
        diff = (s.get("live_difference") or {}).get("tob_mean_Nm", {}).get("difference")
        idx = s["regenerative_index_dB"]
        sev = s["stick_slip_severity"]
        yield (f"{s['step']:>4} {_fmt((s['wob_mean_N'] or 0) / 1000, 7, 3)} "
               f"{_fmt(s['bottom_speed_mean_rpm'], 7, 2)} {_fmt(s['tob_mean_Nm'], 7, 2)} "
               f"{_fmt(diff, 7, 3)} {_fmt(idx, 7, 1)} {_fmt(sev, 6, 2)} {s['whirl_direction']}"
               + (" (synchronous)" if s.get("whirl_synchronous") else ""))
    for key, f in report.fits.items():
        if f.get("success"):
            params = ", ".join(f"{k}={_num_text(v)}+-{_num_text(f['uncertainties'][k])}"
                               for k, v in f["parameters"].items())
            fb = ", fallback" if f.get("fallback") else ""
            yield f"fit {key} ({f['model']}{fb}, {f['n_points']} pts, " \
                  f"R2={_num_text(f['r_squared'], '.4f')}, " \
                  f"rmse={_num_text(f['rmse_Nm'])} N m): {params}"
        else:
            yield f"fit {key}: none ({f.get('message')})"
        ff = f.get("form_free")
        if ff:
            dev = ff.get("fit_max_deviation_Nm")
            yield (f"form-free {key} (per-speed means, PCHIP): {ff['shape']}, minimum "
                   f"{_num_text(ff['minimum_Nm'])} N m at "
                   f"{_num_text(ff['minimum_speed_rad_s'] * 60 / (2 * math.pi))} rpm, fall "
                   f"{_num_text(ff['fall_Nm'])}, rise {_num_text(ff['rise_Nm'])} N m"
                   + (f"; fit off the means by <= {_num_text(dev)} N m" if dev is not None
                      else ""))
    yield (f"regenerative check ({reg['n_blades']} blades from {reg['n_blades_source']}): "
           f"max index {_fmt(reg['max_index'], 0, 1).strip()} dB, threshold "
           f"{reg['threshold_dB']} dB (or the noise level of the step's estimate, false alarm "
           f"{reg['false_alarm']:g}), flagged steps: {reg['steps_flagged'] or 'none'}")
    if report.figures:
        yield f"figures: {len(report.figures)} in {Path(report.figures[0]).parent}"


def _num_text(value: Any, spec: str = ".3g") -> str:
    return "n/a" if value is None else format(value, spec)


def _fmt(value: Any, width: int, digits: int) -> str:
    if value is None:
        return "-".rjust(width)
    return f"{value:{width}.{digits}f}"
