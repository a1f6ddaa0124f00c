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
from typing import Annotated, Any, Literal

from pydantic import Field

from rig.config.loader import (
    ConfigModel,
    Integer,
    NonNegative,
    Number,
    Positive,
    read_yaml,
    validate,
)
from rig.config.rig import Limits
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


class _SpinupInterlocks(ConfigModel):
    on_trip: Literal["continue", "abort"]
    stale_timeout_s: Positive
    stop_timeout_s: Positive
    hold_off_s: NonNegative = 2.0
    max_trips_per_stack: Annotated[Integer, Field(ge=0)] = 0


class _SpinupFile(ConfigModel):
    """The shape of a spin-up protocol file."""

    plan: Literal["spinup"] = "spinup"
    description: str = ""
    speeds_rpm: tuple[Number, ...] = Field(min_length=1)
    ramp_rpm_per_s: Positive
    hold_s: NonNegative
    tolerance_rpm: Positive
    interlocks: _SpinupInterlocks


def load_spinup_config(path: str | Path, limits: Limits | None = None) -> SpinupConfig:
    """Load and validate a spin-up protocol with the one loader
    (``FILE:LINE: KEY: expected ..., found ...``); speeds and ramp against the rig's limits
    (default: those of the default rig.yaml)."""
    file = str(path)
    doc = read_yaml(path)
    top = validate(_SpinupFile, doc.data, doc=doc)
    if limits is None:
        from rig.config.rig import load_rig_config

        limits = load_rig_config().limits
    for i, speed in enumerate(top.speeds_rpm):
        if not limits.speed_min_rpm <= speed <= limits.speed_max_rpm:
            raise doc.error(("speeds_rpm", i), "a speed within the rig limits "
                            f"{limits.speed_min_rpm:g}-{limits.speed_max_rpm:g} rpm", speed)
    if top.ramp_rpm_per_s > limits.acceleration_rpm_per_s:
        raise doc.error(("ramp_rpm_per_s",), "a number <= limits.acceleration_rpm_per_s "
                        f"({limits.acceleration_rpm_per_s:g} rpm/s)", top.ramp_rpm_per_s)
    il = top.interlocks
    return SpinupConfig(
        path=file,
        description=top.description,
        speeds_rpm=tuple(float(v) for v in top.speeds_rpm),
        ramp_rpm_per_s=float(top.ramp_rpm_per_s),
        hold_s=float(top.hold_s),
        tolerance_rpm=float(top.tolerance_rpm),
        on_trip=il.on_trip,
        stale_timeout_s=float(il.stale_timeout_s),
        stop_timeout_s=float(il.stop_timeout_s),
        hold_off_s=float(il.hold_off_s),
        max_trips=int(il.max_trips_per_stack),
        raw=dict(doc.data) if isinstance(doc.data, Mapping) else {},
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
