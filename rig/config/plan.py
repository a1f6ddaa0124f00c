"""The TOB protocol file (``config/protocols/*.yaml``): schema, validation, typed settings.

Everything is checked before the motor moves: a bad file raises ``rig.errors.ConfigError``
naming the file, the key path, what was expected and what was found. Unknown keys are errors
too (a typo must not silently fall back to a default).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import yaml

from rig.config.paths import DEFAULT_PROTOCOL
from rig.errors import ConfigError

QUICK_PROTOCOL = DEFAULT_PROTOCOL.with_name("tob-quick.yaml")
RPM_TO_RAD_S = 2.0 * math.pi / 60.0


@dataclass(frozen=True)
class WobCatalogue:
    """Dead-weight WOB: the BHA's own weight plus the first ``n`` disks of the catalogue."""

    bha_weight_N: float
    disks_N: tuple[float, ...]

    def nominal_N(self, n_disks: int) -> float:
        return self.bha_weight_N + float(sum(self.disks_N[:n_disks]))


@dataclass(frozen=True)
class RigLimits:
    """The rig limits the plan and its interlocks use (from rig.yaml ``limits:``)."""

    speed_min_rpm: float = 0.5
    speed_max_rpm: float = 1370.0
    acceleration_rpm_per_s: float = 120.0
    tob_Nm: float = 150.0
    motor_torque_Nm: float = 150.0
    wob_max_N: float = 20000.0
    wob_min_N: float = -5000.0
    lateral_force_N: float = 5000.0
    spindle_min_m: float = 0.0
    spindle_max_m: float = 0.220
    spindle_margin_m: float = 0.005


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


@dataclass(frozen=True)
class AveragingSpec:
    min_revolutions: int
    min_s: float
    max_s: float


@dataclass(frozen=True)
class WobCheckSpec:
    settle_s: float
    average_s: float
    tolerance_fraction: float  # change of Fz across a disk change vs nominal change
    absolute_tolerance_fraction: float  # absolute Fz vs nominal (includes amplifier drift)
    on_fail: str  # "abort" | "warn"


@dataclass(frozen=True)
class InterlockSpec:
    on_trip: str  # "continue" | "abort"
    stale_timeout_s: float
    stop_timeout_s: float
    stick_slip_speed_fraction: float
    stick_slip_time_fraction: float
    hold_off_s: float = 2.0  # after a trip: every condition clear this long before going on
    max_trips_per_stack: int = 2  # more trips in one disk stack abort the run
    suspenders: tuple[Any, ...] | None = None  # rig.run.suspenders names/{name, action}; None: all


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
    limits: RigLimits
    raw: Mapping[str, Any]

    def to_dict(self) -> dict[str, Any]:
        """Plain data for metadata records and checkpoints (``raw`` is the file as written)."""
        out = asdict(self)
        out["raw"] = dict(self.raw)
        return out


# ----------------------------------------------------------------------------- validation


class _Checker:
    """Reads typed values from nested mappings and raises ConfigError with the key path."""

    def __init__(self, file: str) -> None:
        self.file = file

    def fail(self, key: str, expected: str, found: object) -> ConfigError:
        return ConfigError(self.file, key, expected, found)

    def mapping(self, value: object, key: str, allowed: Sequence[str]) -> Mapping[str, Any]:
        if not isinstance(value, Mapping):
            raise self.fail(key or "<top>", "a mapping", value)
        for k in value:
            if k not in allowed:
                where = f"{key}.{k}" if key else str(k)
                raise self.fail(where, f"one of the keys {', '.join(allowed)}", "unknown key")
        return value

    def required(self, m: Mapping[str, Any], key: str, prefix: str) -> Any:
        if key not in m:
            raise self.fail(self.join(prefix, key), "a value", "nothing (missing key)")
        return m[key]

    @staticmethod
    def join(prefix: str, key: str) -> str:
        return f"{prefix}.{key}" if prefix else key

    def number(
        self,
        m: Mapping[str, Any],
        key: str,
        prefix: str,
        *,
        low: float | None = None,
        high: float | None = None,
        strict_low: bool = False,
    ) -> float:
        value = self.required(m, key, prefix)
        return self.check_number(value, self.join(prefix, key), low, high, strict_low)

    def check_number(
        self,
        value: object,
        where: str,
        low: float | None = None,
        high: float | None = None,
        strict_low: bool = False,
    ) -> float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise self.fail(where, "a number", value)
        v = float(value)
        if not math.isfinite(v):
            raise self.fail(where, "a finite number", value)
        if low is not None and (v <= low if strict_low else v < low):
            rel = ">" if strict_low else ">="
            raise self.fail(where, f"a number {rel} {low:g}", value)
        if high is not None and v > high:
            raise self.fail(where, f"a number <= {high:g}", value)
        return v

    def integer(self, m: Mapping[str, Any], key: str, prefix: str, *, low: int = 0) -> int:
        value = self.required(m, key, prefix)
        where = self.join(prefix, key)
        if isinstance(value, bool) or not isinstance(value, int):
            raise self.fail(where, "an integer", value)
        if value < low:
            raise self.fail(where, f"an integer >= {low}", value)
        return int(value)

    def choice(self, m: Mapping[str, Any], key: str, prefix: str, options: Sequence[str]) -> str:
        value = self.required(m, key, prefix)
        if value not in options:
            raise self.fail(self.join(prefix, key), f"one of {', '.join(options)}", value)
        return str(value)

    def number_list(self, value: object, where: str) -> list[float]:
        if not isinstance(value, list) or not value:
            raise self.fail(where, "a non-empty list of numbers", value)
        return [self.check_number(v, f"{where}[{i}]") for i, v in enumerate(value)]


def load_tob_plan_config(
    path: str | Path | None = None,
    *,
    wob: WobCatalogue | None = None,
    limits: RigLimits | None = None,
) -> TobPlanConfig:
    """Load and validate a TOB protocol file (default ``config/protocols/tob.yaml``)."""
    file = Path(path) if path is not None else DEFAULT_PROTOCOL
    try:
        text = file.read_text(encoding="utf-8")
    except OSError as err:
        raise ConfigError(file, "<file>", "a readable protocol file", str(err)) from err
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as err:
        mark = getattr(err, "problem_mark", None)
        where = f"<yaml line {mark.line + 1}>" if mark is not None else "<yaml>"
        raise ConfigError(file, where, "valid YAML", str(err).splitlines()[0]) from err
    return parse_tob_plan_config(data, str(file), wob=wob, limits=limits)


_TOP_KEYS = (
    "plan", "description", "stacks", "speeds_rpm", "order", "repeats", "ramp_rpm_per_s",
    "settle", "averaging", "wob_check", "interlocks",
)


def parse_tob_plan_config(
    data: object,
    file: str = "<protocol>",
    *,
    wob: WobCatalogue | None = None,
    limits: RigLimits | None = None,
) -> TobPlanConfig:
    """Validate an already parsed protocol mapping (see ``load_tob_plan_config``)."""
    c = _Checker(file)
    wob = wob or WobCatalogue(850.0, (167.5,) * 11)
    limits = limits or RigLimits()
    top = c.mapping(data, "", _TOP_KEYS)
    plan = top.get("plan", "tob")
    if plan != "tob":
        raise c.fail("plan", "tob", plan)
    description = top.get("description", "")
    if not isinstance(description, str):
        raise c.fail("description", "a string", description)

    stacks = _parse_stacks(c, c.required(top, "stacks", ""), wob)
    speeds = c.number_list(c.required(top, "speeds_rpm", ""), "speeds_rpm")
    for i, s in enumerate(speeds):
        if not limits.speed_min_rpm <= s <= limits.speed_max_rpm:
            raise c.fail(
                f"speeds_rpm[{i}]",
                f"a speed within the rig limits {limits.speed_min_rpm:g}-"
                f"{limits.speed_max_rpm:g} rpm",
                s,
            )
    if len(set(speeds)) != len(speeds):
        raise c.fail("speeds_rpm", "distinct speeds", speeds)
    order = c.choice(top, "order", "", ("ascending", "descending", "both"))
    repeats = c.integer(top, "repeats", "", low=1) if "repeats" in top else 1
    ramp = c.number(
        top, "ramp_rpm_per_s", "", low=0.0, strict_low=True, high=limits.acceleration_rpm_per_s
    )
    settle = _parse_settle(c, c.required(top, "settle", ""))
    averaging = _parse_averaging(c, c.required(top, "averaging", ""))
    wob_check = _parse_wob_check(c, c.required(top, "wob_check", ""))
    interlocks = _parse_interlocks(c, c.required(top, "interlocks", ""))
    return TobPlanConfig(
        path=file,
        description=description,
        stacks=stacks,
        speeds_rpm=tuple(speeds),
        order=order,
        repeats=repeats,
        ramp_rpm_per_s=ramp,
        settle=settle,
        averaging=averaging,
        wob_check=wob_check,
        interlocks=interlocks,
        limits=limits,
        raw=dict(top),
    )


def _parse_stacks(c: _Checker, value: object, wob: WobCatalogue) -> tuple[StackSpec, ...]:
    m = c.mapping(value, "stacks", ("n_disks", "wob_kN"))
    if ("n_disks" in m) == ("wob_kN" in m):
        raise c.fail("stacks", "exactly one of n_disks or wob_kN", dict(m))
    max_disks = len(wob.disks_N)
    counts: list[int] = []
    if "n_disks" in m:
        raw = m["n_disks"]
        if not isinstance(raw, list) or not raw:
            raise c.fail("stacks.n_disks", "a non-empty list of disk counts", raw)
        for i, n in enumerate(raw):
            if isinstance(n, bool) or not isinstance(n, int) or not 0 <= n <= max_disks:
                raise c.fail(
                    f"stacks.n_disks[{i}]",
                    f"a disk count 0-{max_disks} (the catalogue in rig.yaml)",
                    n,
                )
            counts.append(n)
    else:
        kns = c.number_list(m["wob_kN"], "stacks.wob_kN")
        for i, kn in enumerate(kns):
            n = _disks_for_wob(wob, kn * 1000.0)
            if n is None:
                options = ", ".join(f"{wob.nominal_N(k) / 1000:.3f}" for k in range(max_disks + 1))
                raise c.fail(
                    f"stacks.wob_kN[{i}]",
                    f"a nominal WOB of the disk catalogue within half a disk ({options} kN)",
                    kn,
                )
            counts.append(n)
    if len(set(counts)) != len(counts):
        raise c.fail("stacks", "distinct stacks", counts)
    return tuple(
        StackSpec(index=i, n_disks=n, wob_nominal_N=wob.nominal_N(n)) for i, n in enumerate(counts)
    )


def _disks_for_wob(wob: WobCatalogue, wob_N: float) -> int | None:
    best = min(range(len(wob.disks_N) + 1), key=lambda k: abs(wob.nominal_N(k) - wob_N))
    half = 0.5 * (wob.disks_N[best - 1] if best > 0 else (wob.disks_N[0] if wob.disks_N else 0))
    return best if abs(wob.nominal_N(best) - wob_N) <= half else None


def _parse_tolerance(c: _Checker, value: object, key: str, unit: str) -> Tolerance:
    names = (f"tolerance_{unit}", "tolerance_fraction", f"slope_{unit}_per_s")
    m = c.mapping(value, key, names)
    return Tolerance(
        absolute=c.number(m, names[0], key, low=0.0),
        fraction=c.number(m, names[1], key, low=0.0, high=1.0),
        slope_per_s=c.number(m, names[2], key, low=0.0, strict_low=True),
    )


def _parse_settle(c: _Checker, value: object) -> SettleCriteria:
    keys = ("window_s", "check_every_s", "min_s", "max_s", "tob", "bottom_speed")
    m = c.mapping(value, "settle", keys)
    window = c.number(m, "window_s", "settle", low=0.0, strict_low=True)
    every = c.number(m, "check_every_s", "settle", low=0.0, strict_low=True)
    low = c.number(m, "min_s", "settle", low=0.0)
    high = c.number(m, "max_s", "settle", low=0.0, strict_low=True)
    if high < low:
        raise c.fail("settle.max_s", f"a time >= settle.min_s ({low:g} s)", high)
    if high < window:
        raise c.fail("settle.max_s", f"a time >= settle.window_s ({window:g} s)", high)
    return SettleCriteria(
        window_s=window,
        check_every_s=every,
        min_s=low,
        max_s=high,
        tob=_parse_tolerance(c, c.required(m, "tob", "settle"), "settle.tob", "Nm"),
        bottom_speed=_parse_tolerance(
            c, c.required(m, "bottom_speed", "settle"), "settle.bottom_speed", "rpm"
        ),
    )


def _parse_averaging(c: _Checker, value: object) -> AveragingSpec:
    m = c.mapping(value, "averaging", ("min_revolutions", "min_s", "max_s"))
    revs = c.integer(m, "min_revolutions", "averaging", low=1)
    low = c.number(m, "min_s", "averaging", low=0.0)
    high = c.number(m, "max_s", "averaging", low=0.0, strict_low=True)
    if high < low:
        raise c.fail("averaging.max_s", f"a time >= averaging.min_s ({low:g} s)", high)
    return AveragingSpec(min_revolutions=revs, min_s=low, max_s=high)


def _parse_wob_check(c: _Checker, value: object) -> WobCheckSpec:
    keys = ("settle_s", "average_s", "tolerance_fraction", "absolute_tolerance_fraction",
            "on_fail")
    m = c.mapping(value, "wob_check", keys)
    tol = c.number(m, "tolerance_fraction", "wob_check", low=0.0, strict_low=True, high=1.0)
    absolute = c.number(
        m, "absolute_tolerance_fraction", "wob_check", low=0.0, strict_low=True, high=1.0
    )
    if absolute < tol:
        raise c.fail("wob_check.absolute_tolerance_fraction",
                     f"a fraction >= wob_check.tolerance_fraction ({tol:g})", absolute)
    return WobCheckSpec(
        settle_s=c.number(m, "settle_s", "wob_check", low=0.0),
        average_s=c.number(m, "average_s", "wob_check", low=0.0, strict_low=True),
        tolerance_fraction=tol,
        absolute_tolerance_fraction=absolute,
        on_fail=c.choice(m, "on_fail", "wob_check", ("abort", "warn")),
    )


def _parse_interlocks(c: _Checker, value: object) -> InterlockSpec:
    keys = (
        "on_trip", "stale_timeout_s", "stop_timeout_s", "stick_slip_speed_fraction",
        "stick_slip_time_fraction", "hold_off_s", "max_trips_per_stack", "suspenders",
    )
    m = c.mapping(value, "interlocks", keys)
    suspenders = m.get("suspenders")  # names checked by rig.run.validate (before any bus)
    if suspenders is not None:
        if not isinstance(suspenders, list):
            raise c.fail("interlocks.suspenders", "a list of suspender names", suspenders)
        suspenders = tuple(suspenders)
    return InterlockSpec(
        hold_off_s=c.number(m, "hold_off_s", "interlocks", low=0.0) if "hold_off_s" in m
        else 2.0,
        max_trips_per_stack=c.integer(m, "max_trips_per_stack", "interlocks", low=0)
        if "max_trips_per_stack" in m else 2,
        suspenders=suspenders,
        on_trip=c.choice(m, "on_trip", "interlocks", ("continue", "abort")),
        stale_timeout_s=c.number(m, "stale_timeout_s", "interlocks", low=0.0, strict_low=True),
        stop_timeout_s=c.number(m, "stop_timeout_s", "interlocks", low=0.0, strict_low=True),
        stick_slip_speed_fraction=c.number(
            m, "stick_slip_speed_fraction", "interlocks", low=0.0, high=1.0
        ),
        stick_slip_time_fraction=c.number(
            m, "stick_slip_time_fraction", "interlocks", low=0.0, high=1.0
        ),
    )


def rig_context(rig_config: object) -> tuple[WobCatalogue, RigLimits]:
    """The disk catalogue and limits from a loaded rig config.

    Accepts a ``rig.config.rig.RigConfig`` (attribute ``raw``/``data`` holding the YAML mapping, or
    attributes ``wob``/``limits``) or the plain mapping of rig.yaml.
    """
    data = _as_mapping(rig_config)
    wob_m = _as_mapping(data.get("wob", {}))
    lim = _as_mapping(data.get("limits", {}))
    wob = WobCatalogue(
        bha_weight_N=float(wob_m.get("bha_weight_N", 850.0)),
        disks_N=tuple(float(d) for d in wob_m.get("disks_N", (167.5,) * 11)),
    )
    speed = _as_mapping(lim.get("speed_rpm", {}))
    wob_lim = _as_mapping(lim.get("wob_N", {}))
    travel = _as_mapping(lim.get("spindle_travel_m", {}))
    d = RigLimits()
    limits = RigLimits(
        speed_min_rpm=float(speed.get("min", d.speed_min_rpm)),
        speed_max_rpm=float(speed.get("max", d.speed_max_rpm)),
        acceleration_rpm_per_s=float(lim.get("acceleration_rpm_per_s", d.acceleration_rpm_per_s)),
        tob_Nm=float(lim.get("tob_Nm", d.tob_Nm)),
        motor_torque_Nm=float(lim.get("motor_torque_Nm", d.motor_torque_Nm)),
        wob_max_N=float(wob_lim.get("max", d.wob_max_N)),
        wob_min_N=float(wob_lim.get("min", d.wob_min_N)),
        lateral_force_N=float(lim.get("lateral_force_N", d.lateral_force_N)),
        spindle_min_m=float(travel.get("min", d.spindle_min_m)),
        spindle_max_m=float(travel.get("max", d.spindle_max_m)),
        spindle_margin_m=float(lim.get("spindle_margin_m", d.spindle_margin_m)),
    )
    return wob, limits


def _as_mapping(obj: object) -> Mapping[str, Any]:
    if isinstance(obj, Mapping):
        return obj
    for name in ("raw", "data", "as_dict", "to_dict"):
        attr = getattr(obj, name, None)
        if callable(attr):
            attr = attr()
        if isinstance(attr, Mapping):
            return attr
    out: dict[str, Any] = {}
    for name in ("wob", "limits"):
        if hasattr(obj, name):
            out[name] = getattr(obj, name)
    if hasattr(obj, "__dataclass_fields__"):
        return asdict(obj)  # type: ignore[call-overload]
    return out
