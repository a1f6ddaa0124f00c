"""Up-front checks of a run, before any bus is opened: what would otherwise fail mid-run.

- the plan's size: at most :data:`MAX_TOTAL_STEPS` steps (the plan is generated lazily, but
  results, checkpoints and the progress bar grow with it);
- ramp rate against the stop timeout: the slowest controlled stop (the fastest speed at the
  protocol's ramp) must fit in ``interlocks.stop_timeout_s``;
- every speed and limit against the DBC's signal ranges (MOTOR_CMD target speed and
  acceleration);
- every device the plan needs is in rig.yaml (``devices:``);
- the suspender list of the protocol.

Each failure is a ``rig.errors.ConfigError``: ``FILE: KEY: expected ..., found ...`` (exit 2).
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from typing import Any

from rig.config.plan import TobPlanConfig
from rig.errors import ConfigError
from rig.run.suspenders import parse_suspender_entries

#: Steps of one protocol at most (the default protocol has 99; a month of 1-minute steps is
#: about 43,000).
MAX_TOTAL_STEPS = 50_000
#: The stop must take at most this fraction of the stop timeout (the drive lags its ramp).
STOP_MARGIN = 0.8


def validate_tob_run(cfg: TobPlanConfig, rig_config: Any, db: Any,
                     devices: Iterable[str]) -> None:
    """Every check of the module docstring, for a TOB protocol on a rig config."""
    from rig.plans.tob import sweep_length, total_steps

    n = total_steps(cfg)
    if n > MAX_TOTAL_STEPS:
        raise ConfigError(
            cfg.path, "repeats",
            f"at most {MAX_TOTAL_STEPS} steps in all ({len(cfg.stacks)} stacks x repeats x "
            f"{sweep_length(cfg)} speeds per sweep = {n})", cfg.repeats)
    check_ramp(cfg.path, max(cfg.speeds_rpm), cfg.ramp_rpm_per_s,
               cfg.interlocks.stop_timeout_s)
    check_dbc_ranges(rig_config, db, max(cfg.speeds_rpm), cfg.path)
    check_devices(rig_config, devices)
    il = cfg.interlocks
    parse_suspender_entries(list(il.suspenders) if il.suspenders is not None else None,
                            cfg.path)


def check_ramp(file: str, top_rpm: float, ramp_rpm_per_s: float, stop_timeout_s: float) -> None:
    need = top_rpm / (STOP_MARGIN * stop_timeout_s)
    if ramp_rpm_per_s < need:
        raise ConfigError(
            file, "ramp_rpm_per_s",
            f"a ramp >= {need:.3g} rpm/s ({top_rpm:g} rpm must ramp to 0 within "
            f"{STOP_MARGIN:g} x interlocks.stop_timeout_s = {STOP_MARGIN * stop_timeout_s:g} s)",
            ramp_rpm_per_s)


def _signal_range(db: Any, message: str, signal: str) -> tuple[float, float]:
    sig = db.get_message_by_name(message).get_signal_by_name(signal)
    return float(sig.minimum), float(sig.maximum)


def check_dbc_ranges(rig_config: Any, db: Any, top_rpm: float, protocol: str) -> None:
    """Limits and speeds the host commands must fit the MOTOR_CMD signals of the DBC."""
    rig_file = str(getattr(rig_config, "path", "rig.yaml"))
    raw: Mapping[str, Any] = getattr(rig_config, "raw", rig_config)
    limits = raw.get("limits", {}) or {}
    low, high = _signal_range(db, "MOTOR_CMD", "MotorCmd_TargetSpeed")
    speed = (limits.get("speed_rpm") or {})
    for key in ("min", "max"):
        value = speed.get(key)
        if value is not None and not low <= float(value) <= high:
            raise ConfigError(rig_file, f"limits.speed_rpm.{key}",
                              f"a speed within the DBC's MotorCmd_TargetSpeed range "
                              f"{low:g}..{high:g} rpm", value)
    if not low <= top_rpm <= high:
        raise ConfigError(protocol, "speeds_rpm", f"speeds within the DBC's "
                          f"MotorCmd_TargetSpeed range {low:g}..{high:g} rpm", top_rpm)
    a_low, a_high = _signal_range(db, "MOTOR_CMD", "MotorCmd_Accel")
    accel = limits.get("acceleration_rpm_per_s")
    if accel is not None and not a_low < float(accel) <= a_high:
        raise ConfigError(rig_file, "limits.acceleration_rpm_per_s",
                          f"an acceleration within the DBC's MotorCmd_Accel range "
                          f"{a_low:g}..{a_high:g} rpm/s", accel)


def check_devices(rig_config: Any, devices: Iterable[str]) -> None:
    rig_file = str(getattr(rig_config, "path", "rig.yaml"))
    raw: Mapping[str, Any] = getattr(rig_config, "raw", rig_config)
    present = raw.get("devices") or {}
    for name in devices:
        if name not in present:
            raise ConfigError(rig_file, f"devices.{name}",
                              f"the device {name} (the plan needs it)", "nothing (missing key)")
