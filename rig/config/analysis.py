"""Settings of the analysis (``config/analysis.yaml``), loaded and validated.

Every invalid entry raises :class:`rig.errors.ConfigError` naming the file, the key, what was
expected and what was found.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from rig.config.paths import DEFAULT_ANALYSIS_CONFIG
from rig.errors import ConfigError


@dataclass(frozen=True, slots=True)
class ParameterSpec:
    """Starting value and bounds of one fitted parameter."""

    name: str
    start: float
    lower: float
    upper: float


@dataclass(frozen=True, slots=True)
class TobFitSettings:
    model: str
    speed: str
    min_points: int
    parameters: tuple[ParameterSpec, ...]
    constants: dict[str, float]
    wob_group_gap_N: float = 100.0
    fallback: TobFitSettings | None = None   # fitted where too few points for ``model``


@dataclass(frozen=True, slots=True)
class SpectralSettings:
    window: str = "hann"
    detrend: str = "linear"
    segment_revolutions: float = 8.0
    overlap: float = 0.5
    min_segment_s: float = 2.0
    max_frequency_Hz: float = 200.0


@dataclass(frozen=True, slots=True)
class RegenerativeSettings:
    threshold_dB: float = 10.0
    line_halfwidth_rel: float = 0.04
    floor_band_rel: float = 0.5
    min_floor_bins: int = 6
    harmonic_fallback: bool = True
    false_alarm: float = 1e-3


@dataclass(frozen=True, slots=True)
class StickSlipSettings:
    threshold: float = 1.0
    smoothing_s: float = 0.01


@dataclass(frozen=True, slots=True)
class WhirlSettings:
    min_radius_m: float = 5.0e-6
    min_coherence: float = 0.5
    orbit_sign: float = 1.0
    blocks_per_revolution: int = 32
    synchronous_tolerance: float = 0.05


@dataclass(frozen=True, slots=True)
class FigureSettings:
    steps: bool = True
    dpi: int = 90


@dataclass(frozen=True, slots=True)
class AnalysisConfig:
    """Everything ``rig analyze`` needs besides the recording."""

    source: str
    tob_fit: TobFitSettings
    spectra: SpectralSettings = field(default_factory=SpectralSettings)
    regenerative: RegenerativeSettings = field(default_factory=RegenerativeSettings)
    stick_slip: StickSlipSettings = field(default_factory=StickSlipSettings)
    whirl: WhirlSettings = field(default_factory=WhirlSettings)
    figures: FigureSettings = field(default_factory=FigureSettings)


def _section(doc: Mapping[str, Any], key: str, file: str) -> Mapping[str, Any]:
    value = doc.get(key, {})
    if not isinstance(value, Mapping):
        raise ConfigError(file, key, "a mapping", value)
    return value


def _number(section: Mapping[str, Any], key: str, path: str, file: str, default: float,
            positive: bool = False) -> float:
    value = section.get(key, default)
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ConfigError(file, f"{path}.{key}", "a number", value)
    if positive and not value > 0:
        raise ConfigError(file, f"{path}.{key}", "a number > 0", value)
    return float(value)


def _flag(section: Mapping[str, Any], key: str, path: str, file: str, default: bool) -> bool:
    value = section.get(key, default)
    if not isinstance(value, bool):
        raise ConfigError(file, f"{path}.{key}", "true or false", value)
    return value


def _parameters(raw: Any, path: str, file: str) -> tuple[ParameterSpec, ...]:
    if not isinstance(raw, Mapping) or not raw:
        raise ConfigError(file, path, "a mapping of parameter names to {start, min, max}", raw)
    specs = []
    for name, spec in raw.items():
        key = f"{path}.{name}"
        if not isinstance(spec, Mapping):
            raise ConfigError(file, key, "a mapping {start, min, max}", spec)
        start = _number(spec, "start", key, file, float("nan"))
        lower = _number(spec, "min", key, file, float("-inf"))
        upper = _number(spec, "max", key, file, float("inf"))
        if not lower < upper or not lower <= start <= upper:
            raise ConfigError(file, key, "min < max and min <= start <= max",
                              {"start": start, "min": lower, "max": upper})
        specs.append(ParameterSpec(str(name), start, lower, upper))
    return tuple(specs)


def _model_spec(models: Mapping[str, Any], model: str, file: str
                ) -> tuple[tuple[ParameterSpec, ...], dict[str, float]]:
    """Parameters (start, bounds) and constants of one model of ``tob_fit.models``."""
    from rig.analysis.tob_models import TOB_MODELS

    if model not in models:
        raise ConfigError(file, f"tob_fit.models.{model}", "the parameters of the chosen model",
                          "nothing")
    model_section = models[model]
    if not isinstance(model_section, Mapping):
        raise ConfigError(file, f"tob_fit.models.{model}", "a mapping", model_section)
    params = _parameters(model_section.get("parameters"), f"tob_fit.models.{model}.parameters",
                         file)
    expected = TOB_MODELS[model].parameter_names
    names = tuple(p.name for p in params)
    if names != expected:
        raise ConfigError(file, f"tob_fit.models.{model}.parameters",
                          f"exactly the parameters {list(expected)} in this order", list(names))
    constants_raw = model_section.get("constants", {}) or {}
    if not isinstance(constants_raw, Mapping):
        raise ConfigError(file, f"tob_fit.models.{model}.constants", "a mapping", constants_raw)
    constants = {str(k): _number(constants_raw, k, f"tob_fit.models.{model}.constants", file,
                                 0.0) for k in constants_raw}
    for name in TOB_MODELS[model].constant_names:
        if name not in constants:
            raise ConfigError(file, f"tob_fit.models.{model}.constants.{name}", "a number",
                              "nothing")
    return params, constants


def _tob_fit(doc: Mapping[str, Any], file: str) -> TobFitSettings:
    from rig.analysis.tob_models import TOB_MODELS

    section = _section(doc, "tob_fit", file)
    models = _section(section, "models", file)
    chosen = {}
    for key, default in (("model", "stribeck_viscous"), ("fallback_model", None)):
        name = section.get(key, default)
        if name is not None and name not in TOB_MODELS:
            raise ConfigError(file, f"tob_fit.{key}", f"one of {sorted(TOB_MODELS)}"
                              + (" or null" if key == "fallback_model" else ""), name)
        chosen[key] = name
    speed = section.get("speed", "bottom")
    if speed not in ("bottom", "top"):
        raise ConfigError(file, "tob_fit.speed", "'bottom' or 'top'", speed)
    min_points = section.get("min_points", 4)
    if isinstance(min_points, bool) or not isinstance(min_points, int) or min_points < 2:
        raise ConfigError(file, "tob_fit.min_points", "an integer >= 2", min_points)
    params, constants = _model_spec(models, chosen["model"], file)
    gap = _number(section, "wob_group_gap_N", "tob_fit", file, 100.0, positive=True)
    fallback = None
    if chosen["fallback_model"] is not None:
        fb_params, fb_constants = _model_spec(models, chosen["fallback_model"], file)
        fallback = TobFitSettings(chosen["fallback_model"], speed, min_points, fb_params,
                                  fb_constants, gap)
    return TobFitSettings(chosen["model"], speed, min_points, params, constants, gap, fallback)


def parse_analysis_config(doc: Any, file: str = "<analysis config>") -> AnalysisConfig:
    """Validate a parsed YAML document and build the settings."""
    if not isinstance(doc, Mapping):
        raise ConfigError(file, "(top level)", "a mapping", type(doc).__name__)
    spectra = _section(doc, "spectra", file)
    window = spectra.get("window", "hann")
    detrend = spectra.get("detrend", "linear")
    if not isinstance(window, str):
        raise ConfigError(file, "spectra.window", "a scipy window name", window)
    if detrend not in ("linear", "constant"):
        raise ConfigError(file, "spectra.detrend", "'linear' or 'constant'", detrend)
    overlap = _number(spectra, "overlap", "spectra", file, 0.5)
    if not 0.0 <= overlap < 1.0:
        raise ConfigError(file, "spectra.overlap", "a number in [0, 1)", overlap)
    spectral = SpectralSettings(
        window=window,
        detrend=detrend,
        segment_revolutions=_number(spectra, "segment_revolutions", "spectra", file, 8.0, True),
        overlap=overlap,
        min_segment_s=_number(spectra, "min_segment_s", "spectra", file, 2.0, True),
        max_frequency_Hz=_number(spectra, "max_frequency_Hz", "spectra", file, 200.0, True),
    )
    regen = _section(doc, "regenerative", file)
    min_floor_bins = regen.get("min_floor_bins", 6)
    if isinstance(min_floor_bins, bool) or not isinstance(min_floor_bins, int) \
            or min_floor_bins < 2:
        raise ConfigError(file, "regenerative.min_floor_bins", "an integer >= 2", min_floor_bins)
    regenerative = RegenerativeSettings(
        threshold_dB=_number(regen, "threshold_dB", "regenerative", file, 10.0),
        line_halfwidth_rel=_number(regen, "line_halfwidth_rel", "regenerative", file, 0.04,
                                   True),
        floor_band_rel=_number(regen, "floor_band_rel", "regenerative", file, 0.5, True),
        min_floor_bins=min_floor_bins,
        harmonic_fallback=_flag(regen, "harmonic_fallback", "regenerative", file, True),
        false_alarm=_number(regen, "false_alarm", "regenerative", file, 1e-3),
    )
    if not 0.0 <= regenerative.false_alarm < 0.5:
        raise ConfigError(file, "regenerative.false_alarm", "a probability in [0, 0.5)",
                          regenerative.false_alarm)
    if regenerative.floor_band_rel >= 1.0 or \
            regenerative.line_halfwidth_rel >= regenerative.floor_band_rel:
        raise ConfigError(file, "regenerative", "line_halfwidth_rel < floor_band_rel < 1",
                          {"line_halfwidth_rel": regenerative.line_halfwidth_rel,
                           "floor_band_rel": regenerative.floor_band_rel})
    ss = _section(doc, "stick_slip", file)
    stick_slip = StickSlipSettings(
        threshold=_number(ss, "threshold", "stick_slip", file, 1.0, True),
        smoothing_s=_number(ss, "smoothing_s", "stick_slip", file, 0.01),
    )
    wh = _section(doc, "whirl", file)
    whirl = WhirlSettings(
        min_radius_m=_number(wh, "min_radius_m", "whirl", file, 5.0e-6),
        min_coherence=_number(wh, "min_coherence", "whirl", file, 0.5),
        orbit_sign=_number(wh, "orbit_sign", "whirl", file, 1.0),
        synchronous_tolerance=_number(wh, "synchronous_tolerance", "whirl", file, 0.05),
    )
    blocks = wh.get("blocks_per_revolution", 32)
    if isinstance(blocks, bool) or not isinstance(blocks, int) or blocks < 4:
        raise ConfigError(file, "whirl.blocks_per_revolution", "an integer >= 4", blocks)
    whirl = replace(whirl, blocks_per_revolution=blocks)
    if whirl.orbit_sign not in (1.0, -1.0):
        raise ConfigError(file, "whirl.orbit_sign", "1 or -1", whirl.orbit_sign)
    fig = _section(doc, "figures", file)
    steps = fig.get("steps", True)
    if not isinstance(steps, bool):
        raise ConfigError(file, "figures.steps", "true or false", steps)
    dpi = fig.get("dpi", 90)
    if isinstance(dpi, bool) or not isinstance(dpi, int) or dpi < 20:
        raise ConfigError(file, "figures.dpi", "an integer >= 20", dpi)
    return AnalysisConfig(
        source=file,
        tob_fit=_tob_fit(doc, file),
        spectra=spectral,
        regenerative=regenerative,
        stick_slip=stick_slip,
        whirl=whirl,
        figures=FigureSettings(steps=steps, dpi=dpi),
    )


def load_analysis_config(path: str | Path | None = None) -> AnalysisConfig:
    """Load ``config/analysis.yaml`` (or ``path``) and validate it."""
    import yaml

    file = Path(path) if path is not None else DEFAULT_ANALYSIS_CONFIG
    try:
        text = file.read_text(encoding="utf-8")
    except OSError as err:
        raise ConfigError(file, "(file)", "a readable YAML file", err.strerror) from err
    try:
        doc = yaml.safe_load(text)
    except yaml.YAMLError as err:
        raise ConfigError(file, "(syntax)", "valid YAML", str(err).splitlines()[0]) from err
    return parse_analysis_config(doc, str(file))
