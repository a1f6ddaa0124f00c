"""The TOB protocol file (``config/protocols/*.yaml``): its model and the typed settings.

Everything is checked before the motor moves: a bad file raises ``rig.errors.ConfigError``
(``FILE:LINE: KEY.PATH: expected ..., found ...``). Unknown keys are errors too. The rig limits
and the WOB disk catalogue the plan runs under are the rig config's (:mod:`rig.config.rig`),
never defaults of this module.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import Field, model_validator
from pydantic.dataclasses import dataclass as config_dataclass

from rig.config.loader import (
    DATACLASS,
    ConfigModel,
    Document,
    Fraction,
    Integer,
    NonNegative,
    Number,
    Positive,
    fail,
    read_yaml,
    validate,
)
from rig.config.paths import DEFAULT_PROTOCOL
from rig.config.rig import Limits, RigConfig, WobCatalogue, load_rig_config, validate_rig_mapping

QUICK_PROTOCOL = DEFAULT_PROTOCOL.with_name("tob-quick.yaml")
RPM_TO_RAD_S = 2.0 * math.pi / 60.0
#: The limits the plan and its interlocks use: the rig config's model (one place).
RigLimits = Limits
OpenFraction = Annotated[Number, Field(gt=0, le=1)]


@dataclass(frozen=True)
class StackSpec:
    """One disk stack of the plan."""

    index: int
    n_disks: int
    wob_nominal_N: float

    @property
    def wob_nominal_kN(self) -> float:
        return self.wob_nominal_N / 1000.0


@dataclass(frozen=True)
class Tolerance:
    """``max(absolute, fraction * |mean|)`` on the mean; an absolute bound on the slope."""

    absolute: float
    fraction: float
    slope_per_s: float

    def bound(self, mean: float) -> float:
        return max(self.absolute, self.fraction * abs(mean))


@dataclass(frozen=True)
class SettleCriteria:
    window_s: float
    check_every_s: float
    min_s: float
    max_s: float
    tob: Tolerance  # N m, N m/s
    bottom_speed: Tolerance  # rpm, rpm/s


@config_dataclass(frozen=True, config=DATACLASS)
class AveragingSpec:
    min_revolutions: Annotated[Integer, Field(ge=1)]
    min_s: NonNegative
    max_s: Positive

    @model_validator(mode="after")
    def _ordered(self) -> AveragingSpec:
        if self.max_s < self.min_s:
            raise fail(f"a time >= averaging.min_s ({self.min_s:g} s)", self.max_s, "max_s")
        return self


@config_dataclass(frozen=True, config=DATACLASS)
class WobCheckSpec:
    settle_s: NonNegative
    average_s: Positive
    tolerance_fraction: OpenFraction  # change of Fz across a disk change vs nominal change
    absolute_tolerance_fraction: OpenFraction  # absolute Fz vs nominal (includes drift)
    on_fail: Literal["abort", "warn"]

    @model_validator(mode="after")
    def _ordered(self) -> WobCheckSpec:
        if self.absolute_tolerance_fraction < self.tolerance_fraction:
            raise fail(f"a fraction >= wob_check.tolerance_fraction ({self.tolerance_fraction:g})",
                       self.absolute_tolerance_fraction, "absolute_tolerance_fraction")
        return self


@config_dataclass(frozen=True, config=DATACLASS)
class InterlockSpec:
    on_trip: Literal["continue", "abort"]
    stale_timeout_s: Positive
    stop_timeout_s: Positive
    stick_slip_speed_fraction: Fraction
    stick_slip_time_fraction: Fraction
    hold_off_s: NonNegative = 2.0  # after a trip: every condition clear this long before going on
    max_trips_per_stack: Annotated[Integer, Field(ge=0)] = 2  # more trips in a stack abort the run
    #: rig.run.suspenders names or {name, action} mappings (checked by rig.run.validate before
    #: any bus opens); None: all of them
    suspenders: tuple[Any, ...] | None = None


@dataclass(frozen=True)
class TobPlanConfig:
    """A validated TOB protocol together with the rig limits it runs under."""

    path: str
    description: str
    stacks: tuple[StackSpec, ...]
    speeds_rpm: tuple[float, ...]
    order: str
    repeats: int
    ramp_rpm_per_s: float
    settle: SettleCriteria
    averaging: AveragingSpec
    wob_check: WobCheckSpec
    interlocks: InterlockSpec
    limits: Limits
    raw: Mapping[str, Any]

    def to_dict(self) -> dict[str, Any]:
        """Plain data for metadata records and checkpoints (``raw`` is the file as written)."""
        out = asdict(self)
        out["limits"] = self.limits.model_dump()
        out["raw"] = dict(self.raw)
        return out


# ----------------------------------------------------------------------------- file model
class _TobTolerance(ConfigModel):
    tolerance_Nm: NonNegative
    tolerance_fraction: Fraction
    slope_Nm_per_s: Positive


class _SpeedTolerance(ConfigModel):
    tolerance_rpm: NonNegative
    tolerance_fraction: Fraction
    slope_rpm_per_s: Positive


class _Settle(ConfigModel):
    window_s: Positive
    check_every_s: Positive
    min_s: NonNegative
    max_s: Positive
    tob: _TobTolerance
    bottom_speed: _SpeedTolerance

    @model_validator(mode="after")
    def _ordered(self) -> _Settle:
        if self.max_s < self.min_s:
            raise fail(f"a time >= settle.min_s ({self.min_s:g} s)", self.max_s, "max_s")
        if self.max_s < self.window_s:
            raise fail(f"a time >= settle.window_s ({self.window_s:g} s)", self.max_s, "max_s")
        return self


class _Stacks(ConfigModel):
    n_disks: tuple[Annotated[Integer, Field(ge=0)], ...] | None = Field(None, min_length=1)
    wob_kN: tuple[Number, ...] | None = Field(None, min_length=1)

    @model_validator(mode="after")
    def _one(self) -> _Stacks:
        if (self.n_disks is None) == (self.wob_kN is None):
            raise fail("exactly one of n_disks or wob_kN", self.model_dump(exclude_none=True))
        return self


class ProtocolFile(ConfigModel):
    """The shape of a TOB protocol file."""

    plan: Literal["tob"] = "tob"
    description: Annotated[str, Field(strict=True)] = ""
    stacks: _Stacks
    speeds_rpm: tuple[Number, ...] = Field(min_length=1)
    order: Literal["ascending", "descending", "both"]
    repeats: Annotated[Integer, Field(ge=1)] = 1
    ramp_rpm_per_s: Positive
    settle: _Settle
    averaging: AveragingSpec
    wob_check: WobCheckSpec
    interlocks: InterlockSpec

    @model_validator(mode="after")
    def _distinct(self) -> ProtocolFile:
        if len(set(self.speeds_rpm)) != len(self.speeds_rpm):
            raise fail("distinct speeds", list(self.speeds_rpm), "speeds_rpm")
        return self


# ----------------------------------------------------------------------------- loading
def load_tob_plan_config(path: str | Path | None = None, *, wob: WobCatalogue | None = None,
                         limits: Limits | None = None) -> TobPlanConfig:
    """Load and validate a TOB protocol file (default ``config/protocols/tob.yaml``).

    ``wob`` and ``limits`` come from the rig config; when not given, from the default one.
    """
    file = Path(path) if path is not None else DEFAULT_PROTOCOL
    doc = read_yaml(file)
    return parse_tob_plan_config(doc.data, str(file), wob=wob, limits=limits, doc=doc)


def parse_tob_plan_config(data: object, file: str = "<protocol>", *,
                          wob: WobCatalogue | None = None, limits: Limits | None = None,
                          doc: Document | None = None) -> TobPlanConfig:
    """Validate an already parsed protocol mapping (see ``load_tob_plan_config``)."""
    if wob is None or limits is None:
        default = load_rig_config()
        wob, limits = wob or default.wob, limits or default.limits
    doc = doc or Document(file, data)
    top = validate(ProtocolFile, data, doc=doc)
    for i, speed in enumerate(top.speeds_rpm):
        if speed not in limits.speed_rpm:
            raise doc.error(("speeds_rpm", i), "a speed within the rig limits "
                            f"{limits.speed_min_rpm:g}-{limits.speed_max_rpm:g} rpm", speed)
    if top.ramp_rpm_per_s > limits.acceleration_rpm_per_s:
        raise doc.error(("ramp_rpm_per_s",), "a number <= limits.acceleration_rpm_per_s "
                        f"({limits.acceleration_rpm_per_s:g})", top.ramp_rpm_per_s)
    s, b = top.settle, top.settle.bottom_speed
    settle = SettleCriteria(
        s.window_s, s.check_every_s, s.min_s, s.max_s,
        tob=Tolerance(s.tob.tolerance_Nm, s.tob.tolerance_fraction, s.tob.slope_Nm_per_s),
        bottom_speed=Tolerance(b.tolerance_rpm, b.tolerance_fraction, b.slope_rpm_per_s),
    )
    return TobPlanConfig(
        path=file, description=top.description, stacks=_stacks(doc, top.stacks, wob),
        speeds_rpm=top.speeds_rpm, order=top.order, repeats=top.repeats,
        ramp_rpm_per_s=top.ramp_rpm_per_s, settle=settle, averaging=top.averaging,
        wob_check=top.wob_check, interlocks=top.interlocks, limits=limits, raw=dict(data),  # type: ignore[call-overload]  # a mapping: validated
    )


def _stacks(doc: Document, stacks: _Stacks, wob: WobCatalogue) -> tuple[StackSpec, ...]:
    max_disks = len(wob.disks_N)
    counts: list[int] = []
    for i, n in enumerate(stacks.n_disks or ()):
        if n > max_disks:
            raise doc.error(("stacks", "n_disks", i),
                            f"a disk count 0-{max_disks} (the catalogue in rig.yaml)", n)
        counts.append(n)
    for i, kn in enumerate(stacks.wob_kN or ()):
        k = _disks_for_wob(wob, kn * 1000.0)
        if k is None:
            options = ", ".join(f"{wob.nominal_N(k) / 1000:.3f}" for k in range(max_disks + 1))
            raise doc.error(("stacks", "wob_kN", i), "a nominal WOB of the disk catalogue "
                            f"within half a disk ({options} kN)", kn)
        counts.append(k)
    if len(set(counts)) != len(counts):
        raise doc.error(("stacks",), "distinct stacks", counts)
    return tuple(StackSpec(i, n, wob.nominal_N(n)) for i, n in enumerate(counts))


def _disks_for_wob(wob: WobCatalogue, wob_N: float) -> int | None:
    best = min(range(len(wob.disks_N) + 1), key=lambda k: abs(wob.nominal_N(k) - wob_N))
    half = 0.5 * wob.disks_N[max(best - 1, 0)]
    return best if abs(wob.nominal_N(best) - wob_N) <= half else None


def rig_context(rig_config: RigConfig | Mapping[str, Any]) -> tuple[WobCatalogue, Limits]:
    """The disk catalogue and limits of a loaded rig config (or of a rig.yaml mapping)."""
    if isinstance(rig_config, RigConfig):
        return rig_config.wob, rig_config.limits
    model = validate_rig_mapping(rig_config)
    return model.wob, model.limits
