"""Settings of the analysis (``config/analysis.yaml``): the model and the typed settings.

The section settings are pydantic dataclasses: the file is validated by them, and code that
builds them (tools, tests) gets the same checks. Every invalid entry raises
:class:`rig.errors.ConfigError` (``FILE:LINE: KEY.PATH: expected ..., found ...``).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import AfterValidator, Field, model_validator
from pydantic.dataclasses import dataclass as config_dataclass

from rig.config.loader import (
    DATACLASS,
    ConfigModel,
    Document,
    Flag,
    Integer,
    Number,
    Positive,
    Text,
    fail,
    read_yaml,
    validate,
)
from rig.config.paths import DEFAULT_ANALYSIS_CONFIG
from rig.errors import Found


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


@config_dataclass(frozen=True, config=DATACLASS)
class SpectralSettings:
    window: Text = "hann"
    detrend: Literal["linear", "constant"] = "linear"
    segment_revolutions: Positive = 8.0
    overlap: Annotated[Number, Field(ge=0, lt=1)] = 0.5
    min_segment_s: Positive = 2.0
    max_frequency_Hz: Positive = 200.0


@config_dataclass(frozen=True, config=DATACLASS)
class RegenerativeSettings:
    threshold_dB: Number = 10.0
    line_halfwidth_rel: Positive = 0.04
    floor_band_rel: Annotated[Number, Field(gt=0, lt=1)] = 0.5
    min_floor_bins: Annotated[Integer, Field(ge=2)] = 6
    harmonic_fallback: Flag = True
    false_alarm: Annotated[Number, Field(ge=0, lt=0.5)] = 1e-3

    @model_validator(mode="after")
    def _band(self) -> RegenerativeSettings:
        if self.line_halfwidth_rel >= self.floor_band_rel:
            raise fail(f"a number < floor_band_rel ({self.floor_band_rel:g})",
                       self.line_halfwidth_rel, "line_halfwidth_rel")
        return self


@config_dataclass(frozen=True, config=DATACLASS)
class StickSlipSettings:
    threshold: Positive = 1.0
    smoothing_s: Number = 0.01


def _sign(value: float) -> float:
    if value not in (1.0, -1.0):
        raise fail("1 or -1", value)
    return value


@config_dataclass(frozen=True, config=DATACLASS)
class WhirlSettings:
    min_radius_m: Number = 5.0e-6
    min_coherence: Number = 0.5
    orbit_sign: Annotated[Number, AfterValidator(_sign)] = 1.0
    blocks_per_revolution: Annotated[Integer, Field(ge=4)] = 32
    synchronous_tolerance: Number = 0.05


@config_dataclass(frozen=True, config=DATACLASS)
class FigureSettings:
    steps: Flag = True
    dpi: Annotated[Integer, Field(ge=20)] = 90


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


# ----------------------------------------------------------------------------- file model
class _Bounds(ConfigModel):
    start: Number
    min: Number = float("-inf")
    max: Number = float("inf")

    @model_validator(mode="after")
    def _inside(self) -> _Bounds:
        if not self.min < self.max or not self.min <= self.start <= self.max:
            raise fail("min < max and min <= start <= max", self.model_dump())
        return self


class _ModelSpec(ConfigModel):
    parameters: dict[str, _Bounds] = Field(min_length=1)
    constants: dict[str, Number] = {}


class _TobFit(ConfigModel):
    model: str = "stribeck_viscous"
    fallback_model: str | None = None
    speed: Literal["bottom", "top"] = "bottom"
    min_points: Annotated[Integer, Field(ge=2)] = 4
    wob_group_gap_N: Positive = 100.0
    models: dict[str, _ModelSpec] = {}

    @model_validator(mode="after")
    def _models(self) -> _TobFit:
        from rig.analysis.tob_models import TOB_MODELS

        for key in ("model", "fallback_model"):
            name = getattr(self, key)
            if key == "model" or name is not None:
                if name not in TOB_MODELS:
                    expected = f"one of {sorted(TOB_MODELS)}"
                    raise fail(expected + (" or null" if key == "fallback_model" else ""),
                               name, key)
                spec = self.models.get(name)
                if spec is None:
                    raise fail("the parameters of the chosen model", Found("nothing"),
                               "models", name)
                wanted = TOB_MODELS[name].parameter_names
                if tuple(spec.parameters) != wanted:
                    raise fail(f"exactly the parameters {list(wanted)} in this order",
                               list(spec.parameters), "models", name, "parameters")
                for const in TOB_MODELS[name].constant_names:
                    if const not in spec.constants:
                        raise fail("a number", Found("nothing"), "models", name, "constants",
                                   const)
        return self

    def settings(self, name: str, fallback: TobFitSettings | None = None) -> TobFitSettings:
        spec = self.models[name]
        params = tuple(ParameterSpec(n, b.start, b.min, b.max) for n, b in spec.parameters.items())
        return TobFitSettings(name, self.speed, self.min_points, params, dict(spec.constants),
                              self.wob_group_gap_N, fallback)


class AnalysisFile(ConfigModel):
    """The shape of analysis.yaml."""

    tob_fit: _TobFit
    spectra: SpectralSettings = SpectralSettings()
    regenerative: RegenerativeSettings = RegenerativeSettings()
    stick_slip: StickSlipSettings = StickSlipSettings()
    whirl: WhirlSettings = WhirlSettings()
    figures: FigureSettings = FigureSettings()


def parse_analysis_config(doc: Any, file: str = "<analysis config>", *,
                          document: Document | None = None) -> AnalysisConfig:
    """Validate a parsed YAML document and build the settings."""
    top = validate(AnalysisFile, doc, file, doc=document)
    fit = top.tob_fit
    fallback = fit.settings(fit.fallback_model) if fit.fallback_model is not None else None
    return AnalysisConfig(source=file, tob_fit=fit.settings(fit.model, fallback),
                          spectra=top.spectra, regenerative=top.regenerative,
                          stick_slip=top.stick_slip, whirl=top.whirl, figures=top.figures)


def load_analysis_config(path: str | Path | None = None) -> AnalysisConfig:
    """Load ``config/analysis.yaml`` (or ``path``) and validate it."""
    file = Path(path) if path is not None else DEFAULT_ANALYSIS_CONFIG
    doc = read_yaml(file)
    return parse_analysis_config(doc.data, str(file), document=doc)
