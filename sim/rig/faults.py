"""Faults injected into the simulated rig by name and simulated time.

A fault comes from the ``faults:`` list of ``config/sim.yaml`` (or a fault file of the same
shape, read by ``rig.config.sim.load_faults``) or from a command-line spec ``NAME@T[:DURATION][:DEVICE]`` (``torque_spike@12``,
``silent_node@3:2:lvdt``, ``stuck_sensor@5:bottom_encoder``). What each one does:

- ``dropped_frames``: each frame of the device is lost with probability ``fraction``
  (default 0.5); the sample counter still advances, so the receiver sees the gaps.
- ``stuck_sensor``: the device keeps sending its last values (counter and status go on, status
  stays OK: a fault the host has to detect from the data).
- ``noise_burst``: the device's noise is multiplied by ``factor`` (default 20).
- ``torque_spike``: a half-sine torque on the bit of ``amplitude_Nm`` (default 1.3 times the
  rig's ``limits.tob_Nm``) over ``duration_s`` (default 0.05 s); physical, so the dynamometer,
  the motor and the encoders all see it.
- ``silent_node``: the node sends nothing (data nor heartbeat); its counters keep running.
- ``late_frames``: the device's frames arrive ``delay_s`` late (default 0.05 s): stamped and
  sent at sample time + delay, after frames of other devices.
- ``bus_off``: the node's CAN controller goes bus-off: it sends and receives nothing, then
  restarts (counters from 0, a BOOT heartbeat first). The motor drive quick-stops and latches
  fault BUS_OFF. Without a device every node goes bus-off.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from sim.errors import ConfigError

FAULT_NAMES = (
    "dropped_frames",
    "stuck_sensor",
    "noise_burst",
    "torque_spike",
    "silent_node",
    "late_frames",
    "bus_off",
)
DEVICE_NAMES = (
    "motor",
    "dynamometer",
    "top_encoder",
    "bottom_encoder",
    "eddy_probes",
    "lvdt",
    "load_cell",
)
DEFAULT_DURATION_S = {"torque_spike": 0.05, "bus_off": 0.5}
DEFAULT_DEVICE: dict[str, str | None] = {"bus_off": None}
PARAMETERS: dict[str, dict[str, float | None]] = {
    "dropped_frames": {"fraction": 0.5},
    "stuck_sensor": {},
    "noise_burst": {"factor": 20.0},
    "torque_spike": {"amplitude_Nm": None},  # None: 1.3 x limits.tob_Nm
    "silent_node": {},
    "late_frames": {"delay_s": 0.05},
    "bus_off": {},
}
SPEC_FORMAT = "NAME@T[:DURATION][:DEVICE]"


@dataclass(frozen=True, slots=True)
class Fault:
    """One injected fault: active for ``at_s <= t < at_s + duration_s`` of simulated time."""

    name: str
    at_s: float
    duration_s: float
    device: str | None
    params: Mapping[str, float] = field(default_factory=dict)

    @property
    def end_s(self) -> float:
        return self.at_s + self.duration_s

    def active(self, t_s: float) -> bool:
        return self.at_s <= t_s < self.end_s

    def overlaps(self, t0_s: float, t1_s: float) -> bool:
        return self.at_s < t1_s and t0_s < self.end_s

    def param(self, key: str) -> float:
        return float(self.params[key])


def _number(source: str, key: str, value: Any, *, positive: bool) -> float:
    try:
        number = float(value)
    except (TypeError, ValueError):
        number = math.nan
    if isinstance(value, bool) or not math.isfinite(number) or number < 0 or (positive and number == 0):
        raise ConfigError(source, key, "a number > 0" if positive else "a number >= 0", value)
    return number


def make_fault(
    source: str,
    key: str,
    name: Any,
    at_s: Any,
    duration_s: Any = None,
    device: Any = None,
    params: Mapping[str, Any] | None = None,
) -> Fault:
    """Validate one fault; ``source`` and ``key`` name where it came from in errors."""
    if name not in FAULT_NAMES:
        raise ConfigError(source, f"{key}.name", f"one of {', '.join(FAULT_NAMES)}", name)
    at = _number(source, f"{key}.at_s", at_s, positive=False)
    if duration_s is None:
        duration = DEFAULT_DURATION_S.get(name, 1.0)
    else:
        duration = _number(source, f"{key}.duration_s", duration_s, positive=True)
    if device is None:
        device = DEFAULT_DEVICE.get(name, "dynamometer")
    elif device not in DEVICE_NAMES:
        raise ConfigError(source, f"{key}.device", f"one of {', '.join(DEVICE_NAMES)}", device)
    if name == "torque_spike" and device != "dynamometer":
        raise ConfigError(source, f"{key}.device", "dynamometer (a torque spike acts on the bit)", device)
    values: dict[str, float] = {}
    given = dict(params or {})
    for pname, default in PARAMETERS[name].items():
        if pname in given:
            values[pname] = _number(source, f"{key}.{pname}", given.pop(pname), positive=True)
        elif default is not None:
            values[pname] = default
    if given:
        allowed = ", ".join(PARAMETERS[name]) or "none"
        raise ConfigError(source, f"{key}.{next(iter(given))}", f"a parameter of {name} ({allowed})", "unknown key")
    if name == "dropped_frames" and values["fraction"] > 1.0:
        raise ConfigError(source, f"{key}.fraction", "a fraction in (0, 1]", values["fraction"])
    return Fault(name=name, at_s=at, duration_s=duration, device=device, params=values)


def parse_fault_spec(spec: str) -> Fault:
    """Parse ``NAME@T[:DURATION][:DEVICE]`` (a field after T that is not a number is the device)."""
    source = f"--fault {spec!r}"
    if not isinstance(spec, str) or "@" not in spec:
        raise ConfigError(source, "fault spec", SPEC_FORMAT, spec)
    name, _, rest = spec.partition("@")
    fields = rest.split(":")
    if not fields or fields[0] == "" or len(fields) > 3:
        raise ConfigError(source, "fault spec", SPEC_FORMAT, spec)
    at = fields[0]
    duration: str | None = None
    device: str | None = None
    for extra in fields[1:]:
        if extra == "":
            continue
        try:
            float(extra)
            is_number = True
        except ValueError:
            is_number = False
        if is_number and duration is None and device is None:
            duration = extra
        elif not is_number and device is None:
            device = extra
        else:
            raise ConfigError(source, "fault spec", SPEC_FORMAT, spec)
    try:
        float(at)
    except ValueError:
        raise ConfigError(source, "fault spec: T", "a time in s", at) from None
    return make_fault(source, "fault", name, at, duration, device)


def faults_from_config(entries: Any, source: str, key: str = "faults") -> list[Fault]:
    """The ``faults:`` list of a YAML file: mappings with name, at_s, duration_s, device, params."""
    if entries is None:
        return []
    if not isinstance(entries, list):
        raise ConfigError(source, key, "a list of faults", entries)
    faults = []
    for i, entry in enumerate(entries):
        where = f"{key}[{i}]"
        if isinstance(entry, str):
            try:
                faults.append(parse_fault_spec(entry))
            except ConfigError as err:
                raise ConfigError(source, where, SPEC_FORMAT, err.found) from err
            continue
        if not isinstance(entry, Mapping):
            raise ConfigError(source, where, "a mapping with name and at_s, or a spec string", entry)
        for required in ("name", "at_s"):
            if required not in entry:
                raise ConfigError(source, f"{where}.{required}", "a value (key missing)", None)
        extra = {k: v for k, v in entry.items() if k not in ("name", "at_s", "duration_s", "device")}
        faults.append(
            make_fault(
                source, where, entry["name"], entry["at_s"], entry.get("duration_s"),
                entry.get("device"), extra,
            )
        )
    return faults


def coerce_faults(faults: Iterable[Fault | str | Mapping[str, Any]], source: str = "faults") -> list[Fault]:
    """Faults given to :class:`sim.rig.SimulatedRig` as objects, spec strings or mappings."""
    out: list[Fault] = []
    for i, item in enumerate(faults):
        if isinstance(item, Fault):
            out.append(item)
        elif isinstance(item, str):
            out.append(parse_fault_spec(item))
        else:
            out.extend(faults_from_config([item], source, key=f"faults[{i}]"))
    return out


def device_index(name: str | None, devices: Sequence[str] = DEVICE_NAMES) -> int:
    """Index of a device in kernel order (-1 for ``None``: every node)."""
    return -1 if name is None else devices.index(name)
