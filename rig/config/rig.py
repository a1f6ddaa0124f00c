"""Loading and validating the rig configuration (``config/rig.yaml``) and the CAN database.

``load_rig_config`` turns the YAML file into a :class:`RigConfig`: typed, validated, with the
raw mapping kept in ``.raw`` (that dict is what ``drivers`` and ``sim.rig`` are handed, so
they never import ``rig``). Every invalid value raises :class:`rig.errors.ConfigError` naming
the file, the key path (``limits.speed_rpm.max``), what was expected and what was found.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

#: The repository's config directory (``config/`` beside the packages).
from rig.config.paths import CONFIG_DIR, DEFAULT_RIG_CONFIG  # noqa: F401
from rig.errors import ConfigError

#: Devices the software knows, and the calibration keys each needs (all finite floats).
CALIBRATION_KEYS: dict[str, tuple[str, ...]] = {
    "dynamometer": ("fx_pC_per_N", "fy_pC_per_N", "fz_pC_per_N", "mz_pC_per_Nm"),
    "top_encoder": ("counts_per_rev",),
    "bottom_encoder": ("counts_per_rev",),
    "lvdt": ("gain_m_per_V", "offset_m"),
    "eddy_probes": ("x_gain_m_per_V", "x_offset_m", "y_gain_m_per_V", "y_offset_m"),
    "load_cell": ("gain_N_per_mV", "offset_N"),
    "motor": (),
}
#: Calibration factors that divide (a zero would be a division by zero downstream).
_NONZERO_KEYS = {"fx_pC_per_N", "fy_pC_per_N", "fz_pC_per_N", "mz_pC_per_Nm", "counts_per_rev"}


@dataclass(frozen=True, slots=True)
class Range:
    """A closed interval ``[min, max]`` in the unit its owner's name carries."""

    min: float
    max: float

    def __contains__(self, value: float) -> bool:
        return self.min <= value <= self.max


@dataclass(frozen=True, slots=True)
class Limits:
    """Safety and device limits of the rig (``limits`` in rig.yaml)."""

    speed_rpm: Range
    acceleration_rpm_per_s: float
    quick_stop_decel_rpm_per_s: float
    motor_torque_Nm: float
    tob_Nm: float
    wob_N: Range
    lateral_force_N: float
    spindle_travel_m: Range
    spindle_margin_m: float
    heartbeat_timeout_s: float


@dataclass(frozen=True, slots=True)
class DeviceConfig:
    """Which frames belong to one device (``devices.<name>`` in rig.yaml)."""

    name: str
    frames: tuple[str, ...]
    heartbeat: str | None = None
    command: str | None = None


@dataclass(frozen=True, slots=True)
class WobCatalogue:
    """Dead-weight WOB: the BHA's own weight plus the stacked steel disks."""

    bha_weight_N: float
    disks_N: tuple[float, ...]

    def for_stack_N(self, n_disks: int) -> float:
        """WOB in N with the first ``n_disks`` disks of the catalogue stacked on the BHA."""
        if isinstance(n_disks, bool) or not isinstance(n_disks, int):
            raise ValueError(f"n_disks must be an integer, got {n_disks!r}")
        if not 0 <= n_disks <= len(self.disks_N):
            raise ValueError(f"n_disks must be in 0..{len(self.disks_N)}, got {n_disks}")
        return self.bha_weight_N + math.fsum(self.disks_N[:n_disks])


@dataclass(frozen=True)
class RigConfig:
    """The validated rig configuration. ``raw`` is the YAML mapping as loaded."""

    path: Path
    raw: dict[str, Any]
    rig: str
    bus_spec: str
    bitrate_bps: int
    dbc_path: Path
    devices: dict[str, DeviceConfig]
    stale_periods: int
    calibration: dict[str, dict[str, float]]
    limits: Limits
    wob: WobCatalogue

    def wob_for_stack_N(self, n_disks: int) -> float:
        """Nominal WOB in N for a stack of ``n_disks`` disks (BHA weight included)."""
        return self.wob.for_stack_N(n_disks)

    @property
    def max_disks(self) -> int:
        """How many disks the catalogue holds."""
        return len(self.wob.disks_N)

    def load_dbc(self) -> Any:
        """The CAN database this configuration names (strict cantools load)."""
        return load_dbc(self.dbc_path)


class _Validator:
    """Reads typed values out of the YAML mapping, raising ConfigError with the key path."""

    def __init__(self, file: Path) -> None:
        self.file = file

    def fail(self, key: str, expected: str, found: object) -> ConfigError:
        return ConfigError(self.file, key, expected, found)

    def get(self, node: Mapping[str, Any], key: str, path: str) -> Any:
        if not isinstance(node, Mapping):
            raise self.fail(path.rpartition(".")[0] or path, "a mapping", node)
        if key not in node:
            raise self.fail(path, "a value (key missing)", None)
        return node[key]

    def mapping(self, node: Any, path: str) -> Mapping[str, Any]:
        if not isinstance(node, Mapping):
            raise self.fail(path, "a mapping", node)
        return node

    def number(
        self,
        node: Mapping[str, Any],
        key: str,
        path: str,
        *,
        positive: bool = False,
        nonnegative: bool = False,
        nonzero: bool = False,
    ) -> float:
        value = self.get(node, key, path)
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise self.fail(path, "a number", value)
        value = float(value)
        if not math.isfinite(value):
            raise self.fail(path, "a finite number", value)
        if positive and value <= 0:
            raise self.fail(path, "a number > 0", value)
        if nonnegative and value < 0:
            raise self.fail(path, "a number >= 0", value)
        if nonzero and value == 0:
            raise self.fail(path, "a nonzero number", value)
        return value

    def integer(self, node: Mapping[str, Any], key: str, path: str, *, minimum: int) -> int:
        value = self.get(node, key, path)
        if isinstance(value, bool) or not isinstance(value, int):
            raise self.fail(path, "an integer", value)
        if value < minimum:
            raise self.fail(path, f"an integer >= {minimum}", value)
        return value

    def string(self, node: Mapping[str, Any], key: str, path: str) -> str:
        value = self.get(node, key, path)
        if not isinstance(value, str) or not value.strip():
            raise self.fail(path, "a non-empty string", value)
        return value

    def range(self, node: Mapping[str, Any], key: str, path: str, *, nonnegative: bool) -> Range:
        inner = self.mapping(self.get(node, key, path), path)
        low = self.number(inner, "min", f"{path}.min", nonnegative=nonnegative)
        high = self.number(inner, "max", f"{path}.max", nonnegative=nonnegative)
        if high <= low:
            raise self.fail(f"{path}.max", f"a number > {path}.min ({low})", high)
        return Range(low, high)


def _validate_bus_spec(v: _Validator, spec: str, path: str) -> None:
    if spec != "sim":
        interface, sep, channel = spec.partition(":")
        if not sep or not interface or not channel:
            raise v.fail(path, "'sim' or INTERFACE:CHANNEL (e.g. socketcan:vcan0)", spec)


def _load_limits(v: _Validator, raw: Mapping[str, Any]) -> Limits:
    node = v.mapping(v.get(raw, "limits", "limits"), "limits")
    speed = v.range(node, "speed_rpm", "limits.speed_rpm", nonnegative=True)
    if speed.min <= 0:
        raise v.fail("limits.speed_rpm.min", "a number > 0 (0 means stopped)", speed.min)
    return Limits(
        speed_rpm=speed,
        acceleration_rpm_per_s=v.number(
            node, "acceleration_rpm_per_s", "limits.acceleration_rpm_per_s", positive=True
        ),
        quick_stop_decel_rpm_per_s=v.number(
            node, "quick_stop_decel_rpm_per_s", "limits.quick_stop_decel_rpm_per_s", positive=True
        ),
        motor_torque_Nm=v.number(node, "motor_torque_Nm", "limits.motor_torque_Nm", positive=True),
        tob_Nm=v.number(node, "tob_Nm", "limits.tob_Nm", positive=True),
        wob_N=v.range(node, "wob_N", "limits.wob_N", nonnegative=False),
        lateral_force_N=v.number(node, "lateral_force_N", "limits.lateral_force_N", positive=True),
        spindle_travel_m=v.range(node, "spindle_travel_m", "limits.spindle_travel_m",
                                 nonnegative=True),
        spindle_margin_m=v.number(node, "spindle_margin_m", "limits.spindle_margin_m",
                                  nonnegative=True),
        heartbeat_timeout_s=v.number(node, "heartbeat_timeout_s", "limits.heartbeat_timeout_s",
                                     positive=True),
    )


def _load_devices(v: _Validator, raw: Mapping[str, Any]) -> dict[str, DeviceConfig]:
    node = v.mapping(v.get(raw, "devices", "devices"), "devices")
    devices: dict[str, DeviceConfig] = {}
    for name, spec in node.items():
        path = f"devices.{name}"
        if name not in CALIBRATION_KEYS:
            raise v.fail(path, f"one of {sorted(CALIBRATION_KEYS)}", name)
        spec = v.mapping(spec, path)
        frames = v.get(spec, "frames", f"{path}.frames")
        if (
            not isinstance(frames, list)
            or not frames
            or not all(isinstance(f, str) and f for f in frames)
        ):
            raise v.fail(f"{path}.frames", "a non-empty list of message names", frames)
        optional: dict[str, str | None] = {}
        for key in ("heartbeat", "command"):
            optional[key] = v.string(spec, key, f"{path}.{key}") if key in spec else None
        devices[name] = DeviceConfig(name, tuple(frames), optional["heartbeat"],
                                     optional["command"])
    return devices


def _load_calibration(
    v: _Validator, raw: Mapping[str, Any], devices: Mapping[str, DeviceConfig]
) -> dict[str, dict[str, float]]:
    node = v.mapping(v.get(raw, "calibration", "calibration"), "calibration")
    calibration: dict[str, dict[str, float]] = {}
    for device in devices:
        keys = CALIBRATION_KEYS[device]
        if not keys and device not in node:
            calibration[device] = {}
            continue
        path = f"calibration.{device}"
        inner = v.mapping(v.get(node, device, path), path)
        values: dict[str, float] = {}
        for key, _value in inner.items():
            values[key] = v.number(inner, key, f"{path}.{key}", nonzero=key in _NONZERO_KEYS)
        for key in keys:
            if key not in values:
                v.get(inner, key, f"{path}.{key}")  # raises: key missing
        if "counts_per_rev" in values and (
            values["counts_per_rev"] != int(values["counts_per_rev"])
            or values["counts_per_rev"] < 1
        ):
            raise v.fail(f"{path}.counts_per_rev", "a positive integer", inner["counts_per_rev"])
        if "amplifier_range_pC" in values and values["amplifier_range_pC"] <= 0:
            raise v.fail(f"{path}.amplifier_range_pC", "a number > 0", values["amplifier_range_pC"])
        calibration[device] = values
    return calibration


def _load_wob(v: _Validator, raw: Mapping[str, Any]) -> WobCatalogue:
    node = v.mapping(v.get(raw, "wob", "wob"), "wob")
    bha = v.number(node, "bha_weight_N", "wob.bha_weight_N", positive=True)
    disks = v.get(node, "disks_N", "wob.disks_N")
    if not isinstance(disks, list) or not disks:
        raise v.fail("wob.disks_N", "a non-empty list of disk weights in N", disks)
    weights = tuple(
        v.number({"w": w}, "w", f"wob.disks_N[{i}]", positive=True) for i, w in enumerate(disks)
    )
    return WobCatalogue(bha, weights)


def _check_frames_in_dbc(
    v: _Validator, devices: Mapping[str, DeviceConfig], dbc_path: Path
) -> None:
    db = load_dbc(dbc_path)
    names = {m.name for m in db.messages}
    for device in devices.values():
        for key, frames in (("frames", device.frames), ("heartbeat", (device.heartbeat,)),
                            ("command", (device.command,))):
            for frame in frames:
                if frame is not None and frame not in names:
                    raise v.fail(f"devices.{device.name}.{key}",
                                 f"a message of {dbc_path.name}", frame)


def parse_rig_config(raw: Any, path: Path | str = "<rig config>", *,
                     check_dbc: bool = True) -> RigConfig:
    """Validate an already loaded rig.yaml mapping (``path`` names it in errors)."""
    path = Path(path)
    v = _Validator(path)
    raw = v.mapping(raw, "<top level>")
    rig_name = v.string(raw, "rig", "rig")
    bus = v.mapping(v.get(raw, "bus", "bus"), "bus")
    bus_spec = v.string(bus, "spec", "bus.spec")
    _validate_bus_spec(v, bus_spec, "bus.spec")
    bitrate = v.integer(bus, "bitrate_bps", "bus.bitrate_bps", minimum=1)
    dbc_name = v.string(raw, "dbc", "dbc")
    dbc_path = (path.parent / dbc_name).resolve()
    if not dbc_path.is_file():
        raise v.fail("dbc", f"an existing DBC file (relative to {path.name})", dbc_name)
    devices = _load_devices(v, raw)
    stale_periods = v.integer(raw, "stale_periods", "stale_periods", minimum=1)
    calibration = _load_calibration(v, raw, devices)
    limits = _load_limits(v, raw)
    wob = _load_wob(v, raw)
    if check_dbc:
        _check_frames_in_dbc(v, devices, dbc_path)
    return RigConfig(
        path=path,
        raw=dict(raw),
        rig=rig_name,
        bus_spec=bus_spec,
        bitrate_bps=bitrate,
        dbc_path=dbc_path,
        devices=devices,
        stale_periods=stale_periods,
        calibration=calibration,
        limits=limits,
        wob=wob,
    )


def load_yaml(path: Path | str) -> Any:
    """Read a YAML file; unreadable or malformed files raise ConfigError."""
    import yaml

    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as err:
        raise ConfigError(path, "<file>", "a readable YAML file", err.strerror or str(err)) from err
    try:
        return yaml.safe_load(text)
    except yaml.YAMLError as err:
        mark = getattr(err, "problem_mark", None)
        where = f"line {mark.line + 1}" if mark is not None else "<file>"
        raise ConfigError(path, where, "valid YAML", str(getattr(err, "problem", err))) from err


def load_rig_config(path: Path | str | None = None) -> RigConfig:
    """Load and validate rig.yaml (default: ``config/rig.yaml`` of the repository)."""
    path = Path(path) if path is not None else DEFAULT_RIG_CONFIG
    return parse_rig_config(load_yaml(path), path)


_DBC_CACHE: dict[tuple[str, int, int], Any] = {}


def load_dbc(path: Path | str) -> Any:
    """Load a DBC strictly with cantools; a bad file raises ConfigError naming it.

    Loaded databases are cached by (path, mtime, size): treat the result as read-only.
    """
    import cantools

    path = Path(path).resolve()
    try:
        stat = path.stat()
    except OSError as err:
        raise ConfigError(path, "<file>", "a readable DBC file", err.strerror or str(err)) from err
    key = (str(path), stat.st_mtime_ns, stat.st_size)
    cached = _DBC_CACHE.get(key)
    if cached is not None:
        return cached
    try:
        db = cantools.database.load_file(str(path), database_format="dbc", strict=True)
    except Exception as err:  # cantools raises a zoo: ParseError, UnsupportedDatabaseFormatError,
        # Error (strict overlap checks), ValueError ...
        raise ConfigError(path, "<file>", "a valid DBC (strict cantools load)",
                          f"{type(err).__name__}: {err}") from err
    _DBC_CACHE[key] = db
    return db
