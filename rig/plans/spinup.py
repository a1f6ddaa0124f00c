"""The spin-up check: a small plan on the run engine, beside the TOB experiment.

For each speed of the protocol (``config/protocols/spinup.yaml``): ramp the motor to it, hold
``hold_s``, read the drive's actual speed (the engine's reply to ``ReadMotor``) and compare it
with the command; a speed off by more than ``tolerance_rpm`` aborts the check. The motor ends
at zero. Only generic engine messages are used (``SetMotorSpeed``, ``Sleep``, ``ReadMotor``,
``Note``, ``StopMotor``, ``Abort``), and the plan reacts to every reply: a trip (a suspender
fired) ends the check.
"""

from __future__ import annotations

from collections.abc import Generator, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from rig.config.plan import RigLimits, _Checker
from rig.errors import ConfigError
from rig.plans.messages import (
    Abort,
    Interrupted,
    Msg,
    Note,
    ReadMotor,
    SetMotorSpeed,
    Sleep,
    StopMotor,
)


@dataclass(frozen=True)
class SpinupConfig:
    path: str
    description: str
    speeds_rpm: tuple[float, ...]
    ramp_rpm_per_s: float
    hold_s: float
    tolerance_rpm: float
    on_trip: str
    stale_timeout_s: float
    stop_timeout_s: float
    hold_off_s: float
    max_trips: int
    raw: Mapping[str, Any]


@dataclass(frozen=True)
class SpinupPoint:
    speed_cmd_rpm: float
    speed_read_rpm: float | None
    ok: bool


_TOP = ("plan", "description", "speeds_rpm", "ramp_rpm_per_s", "hold_s", "tolerance_rpm",
        "interlocks")
_INTERLOCKS = ("on_trip", "stale_timeout_s", "stop_timeout_s", "hold_off_s",
               "max_trips_per_stack")


def load_spinup_config(path: str | Path, limits: RigLimits | None = None) -> SpinupConfig:
    """Load and validate a spin-up protocol (``FILE: KEY: expected ..., found ...``)."""
    file = str(path)
    try:
        data = yaml.safe_load(Path(path).read_text(encoding="utf-8"))
    except (OSError, yaml.YAMLError, UnicodeDecodeError) as err:
        raise ConfigError(file, "<file>", "a readable YAML protocol", str(err).splitlines()[0]) \
            from err
    limits = limits or RigLimits()
    c = _Checker(file)
    top = c.mapping(data, "", _TOP)
    if top.get("plan", "spinup") != "spinup":
        raise c.fail("plan", "spinup", top.get("plan"))
    speeds = c.number_list(c.required(top, "speeds_rpm", ""), "speeds_rpm")
    for i, s in enumerate(speeds):
        if not limits.speed_min_rpm <= s <= limits.speed_max_rpm:
            raise c.fail(f"speeds_rpm[{i}]", f"a speed within the rig limits "
                         f"{limits.speed_min_rpm:g}-{limits.speed_max_rpm:g} rpm", s)
    il = c.mapping(c.required(top, "interlocks", ""), "interlocks", _INTERLOCKS)
    return SpinupConfig(
        path=file,
        description=str(top.get("description", "")),
        speeds_rpm=tuple(speeds),
        ramp_rpm_per_s=c.number(top, "ramp_rpm_per_s", "", low=0.0, strict_low=True,
                                high=limits.acceleration_rpm_per_s),
        hold_s=c.number(top, "hold_s", "", low=0.0),
        tolerance_rpm=c.number(top, "tolerance_rpm", "", low=0.0, strict_low=True),
        on_trip=c.choice(il, "on_trip", "interlocks", ("continue", "abort")),
        stale_timeout_s=c.number(il, "stale_timeout_s", "interlocks", low=0.0, strict_low=True),
        stop_timeout_s=c.number(il, "stop_timeout_s", "interlocks", low=0.0, strict_low=True),
        hold_off_s=c.number(il, "hold_off_s", "interlocks", low=0.0),
        max_trips=c.integer(il, "max_trips_per_stack", "interlocks", low=0),
        raw=dict(top),
    )


def spinup_plan(cfg: SpinupConfig, points: list[SpinupPoint] | None = None
                ) -> Generator[Msg, Any, list[SpinupPoint]]:
    """The plan; the points checked are appended to ``points`` (and returned)."""
    points = [] if points is None else points
    previous = 0.0
    for rpm in cfg.speeds_rpm:
        reply = yield SetMotorSpeed(rpm, cfg.ramp_rpm_per_s)
        if not isinstance(reply, Interrupted):
            reply = yield Sleep(abs(rpm - previous) / cfg.ramp_rpm_per_s + cfg.hold_s)
        if isinstance(reply, Interrupted):
            yield Abort(f"spin-up check at {rpm:g} rpm stopped: {reply.trip.message}")
            return points
        read = yield ReadMotor()
        ok = read is None or abs(read - rpm) <= cfg.tolerance_rpm  # None: a dry run
        points.append(SpinupPoint(rpm, read, ok))
        shown = "no reading" if read is None else f"{read:.2f} rpm"
        yield Note(f"spin-up {rpm:g} rpm: drive reports {shown} "
                   f"({'ok' if ok else f'off by more than {cfg.tolerance_rpm:g} rpm'})")
        if not ok:
            yield Abort(f"spin-up check: the drive reports {shown} for {rpm:g} rpm commanded")
            return points
        previous = rpm
    yield StopMotor(reason="spin-up check done")
    return points
