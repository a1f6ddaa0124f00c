"""The rig configuration (``config/rig.yaml``) and the CAN database.

``load_rig_config`` turns the YAML file into a :class:`RigConfig`: typed, validated, with the
raw mapping kept in ``.raw`` (that dict is what ``drivers`` and ``sim.rig`` are handed, so
they never import ``rig``). The rig's safety limits and its WOB disk catalogue are modelled
here and only here (:class:`Limits`, :class:`WobCatalogue`); plans and interlocks take them
from a loaded rig config.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import AfterValidator, Field, field_validator, model_validator

#: The repository's config directory (``config/`` beside the packages).
from rig.config.loader import (
    ConfigModel,
    Document,
    Integer,
    NonNegative,
    Number,
    Positive,
    Text,
    fail,
    read_yaml,
    validate,
)
from rig.config.paths import CONFIG_DIR, DEFAULT_RIG_CONFIG  # noqa: F401
from rig.errors import ConfigError, Found

DeviceName = Literal["motor", "dynamometer", "top_encoder", "bottom_encoder", "lvdt",
                     "eddy_probes", "load_cell"]


def _nonzero(value: float) -> float:
    if value == 0:
        raise fail("a nonzero number", value)
    return value


NonZero = Annotated[Number, AfterValidator(_nonzero)]
Count = Annotated[Integer, Field(ge=1)]


class Range(ConfigModel):
    """A closed interval ``[min, max]`` in the unit its owner's name carries."""

    min: Number
    max: Number

    @model_validator(mode="after")
    def _ordered(self) -> Range:
        if self.max <= self.min:
            raise fail(f"a number > min ({self.min:g})", self.max, "max")
        return self

    def __contains__(self, value: float) -> bool:
        return self.min <= value <= self.max


class NonNegativeRange(Range):
    min: NonNegative
    max: NonNegative


class Limits(ConfigModel):
    """Safety and device limits of the rig (``limits`` in rig.yaml): the one place of them."""

    speed_rpm: NonNegativeRange
    acceleration_rpm_per_s: Positive
    quick_stop_decel_rpm_per_s: Positive
    motor_torque_Nm: Positive
    tob_Nm: Positive
    wob_N: Range
    lateral_force_N: Positive
    spindle_travel_m: NonNegativeRange
    spindle_margin_m: NonNegative
    heartbeat_timeout_s: Positive

    @field_validator("speed_rpm")
    @classmethod
    def _moving(cls, value: Range) -> Range:
        if value.min <= 0:
            raise fail("a number > 0 (0 means stopped)", value.min, "min")
        return value

    # flat names, as the plan and the interlocks read them
    @property
    def speed_min_rpm(self) -> float:
        return self.speed_rpm.min

    @property
    def speed_max_rpm(self) -> float:
        return self.speed_rpm.max

    @property
    def wob_min_N(self) -> float:
        return self.wob_N.min

    @property
    def wob_max_N(self) -> float:
        return self.wob_N.max

    @property
    def spindle_min_m(self) -> float:
        return self.spindle_travel_m.min

    @property
    def spindle_max_m(self) -> float:
        return self.spindle_travel_m.max


class WobCatalogue(ConfigModel):
    """Dead-weight WOB: the BHA's own weight plus the stacked steel disks (``wob``)."""

    bha_weight_N: Positive
    disks_N: tuple[Positive, ...] = Field(min_length=1)

    def for_stack_N(self, n_disks: int) -> float:
        """WOB in N with the first ``n_disks`` disks of the catalogue stacked on the BHA."""
        if isinstance(n_disks, bool) or not isinstance(n_disks, int):
            raise ValueError(f"n_disks must be an integer, got {n_disks!r}")
        if not 0 <= n_disks <= len(self.disks_N):
            raise ValueError(f"n_disks must be in 0..{len(self.disks_N)}, got {n_disks}")
        return self.nominal_N(n_disks)

    def nominal_N(self, n_disks: int) -> float:
        """WOB in N of the first ``n_disks`` disks, unchecked."""
        return self.bha_weight_N + math.fsum(self.disks_N[:n_disks])


class Bus(ConfigModel):
    spec: Text
    bitrate_bps: Count
    #: further keyword arguments of python-can's ``can.Bus`` for this adapter (e.g.
    #: ``app_name`` for Vector, ``tty_baudrate`` for slcan); the spec's ``?KEY=VALUE`` wins
    options: dict[Text, str | int | float | bool] = Field(default_factory=dict)

    @field_validator("spec")
    @classmethod
    def _spec(cls, spec: str) -> str:
        interface, sep, channel = spec.partition(":")
        if spec != "sim" and (not sep or not interface or not channel):
            raise fail("'sim' or INTERFACE:CHANNEL (e.g. socketcan:vcan0)", spec)
        return spec


class DeviceSpec(ConfigModel):
    frames: tuple[Text, ...] = Field(min_length=1)
    heartbeat: Text | None = None
    command: Text | None = None


class DynamometerCalibration(ConfigModel):
    fx_pC_per_N: NonZero
    fy_pC_per_N: NonZero
    fz_pC_per_N: NonZero
    mz_pC_per_Nm: NonZero
    amplifier_range_pC: Positive


class EncoderCalibration(ConfigModel):
    counts_per_rev: Count


class LvdtCalibration(ConfigModel):
    gain_m_per_V: NonZero
    offset_m: Number


class EddyCalibration(ConfigModel):
    x_gain_m_per_V: NonZero
    x_offset_m: Number
    y_gain_m_per_V: NonZero
    y_offset_m: Number


class LoadCellCalibration(ConfigModel):
    gain_N_per_mV: NonZero
    offset_N: Number


class MotorCalibration(ConfigModel):
    pass


class Calibration(ConfigModel):
    """Raw device units <-> SI, per device (a device listed in ``devices`` needs its entry)."""

    dynamometer: DynamometerCalibration | None = None
    top_encoder: EncoderCalibration | None = None
    bottom_encoder: EncoderCalibration | None = None
    lvdt: LvdtCalibration | None = None
    eddy_probes: EddyCalibration | None = None
    load_cell: LoadCellCalibration | None = None
    motor: MotorCalibration | None = None

    @field_validator("*", mode="before")
    @classmethod
    def _given(cls, value: Any) -> Any:
        if value is None:
            raise fail("a mapping", None)
        return value


class Borehole(ConfigModel):
    """The borehole the BHA turns in (the live view draws its clearance around the orbit)."""

    clearance_m: Positive


class RigFile(ConfigModel):
    """The shape of rig.yaml."""

    rig: Text
    bus: Bus
    dbc: Text
    devices: dict[DeviceName, DeviceSpec]
    stale_periods: Count
    calibration: Calibration
    limits: Limits
    wob: WobCatalogue
    borehole: Borehole | None = None

    @model_validator(mode="after")
    def _calibrated(self) -> RigFile:
        for name in self.devices:
            if name != "motor" and getattr(self.calibration, name) is None:
                raise fail("a value (key missing)", Found("nothing"), "calibration", name)
        return self


@dataclass(frozen=True, slots=True)
class DeviceConfig:
    """Which frames belong to one device (``devices.<name>`` in rig.yaml)."""

    name: str
    frames: tuple[str, ...]
    heartbeat: str | None = None
    command: str | None = None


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
    bus_options: dict[str, Any] = field(default_factory=dict)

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


def parse_rig_config(raw: Any, path: Path | str = "<rig config>", *, check_dbc: bool = True,
                     doc: Document | None = None) -> RigConfig:
    """Validate an already loaded rig.yaml mapping (``path`` names it in errors)."""
    path = Path(path)
    doc = doc or Document(str(path), raw)
    model = validate(RigFile, raw, doc=doc)
    dbc_path = (path.parent / model.dbc).resolve()
    if not dbc_path.is_file():
        raise doc.error(("dbc",), f"an existing DBC file (relative to {path.name})", model.dbc)
    devices: dict[str, DeviceConfig] = {
        name: DeviceConfig(name, spec.frames, spec.heartbeat, spec.command)
        for name, spec in model.devices.items()}
    if check_dbc:
        names = {m.name for m in load_dbc(dbc_path).messages}
        for device in devices.values():
            for key, frames in (("frames", device.frames), ("heartbeat", (device.heartbeat,)),
                                ("command", (device.command,))):
                for frame in frames:
                    if frame is not None and frame not in names:
                        raise doc.error(("devices", device.name, key),
                                        f"a message of {dbc_path.name}", frame)
    calibration: dict[str, dict[str, float]] = {
        name: (section.model_dump() if (section := getattr(model.calibration, name)) else {})
        for name in devices}
    return RigConfig(path=path, raw=dict(raw), rig=model.rig, bus_spec=model.bus.spec,
                     bitrate_bps=model.bus.bitrate_bps, bus_options=dict(model.bus.options),
                     dbc_path=dbc_path, devices=devices,
                     stale_periods=model.stale_periods, calibration=calibration,
                     limits=model.limits, wob=model.wob)


def validate_rig_mapping(raw: Any, file: str = "<rig config>") -> RigFile:
    """The limits, disk catalogue and the rest of a rig.yaml mapping, without file checks."""
    return validate(RigFile, raw, file)


def load_rig_config(path: Path | str | None = None) -> RigConfig:
    """Load and validate rig.yaml (default: ``config/rig.yaml`` of the repository)."""
    path = Path(path) if path is not None else DEFAULT_RIG_CONFIG
    doc = read_yaml(path)
    return parse_rig_config(doc.data, path, doc=doc)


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
        raise ConfigError(path, "(file)", "a readable DBC file",
                          Found(err.strerror or str(err))) from err
    key = (str(path), stat.st_mtime_ns, stat.st_size)
    cached = _DBC_CACHE.get(key)
    if cached is not None:
        return cached
    try:
        db = cantools.database.load_file(str(path), database_format="dbc", strict=True)
    except Exception as err:  # cantools raises a zoo: ParseError, UnsupportedDatabaseFormatError,
        # Error (strict overlap checks), ValueError ...
        raise ConfigError(path, "(file)", "a valid DBC (strict cantools load)",
                          f"{type(err).__name__}: {err}") from err
    _DBC_CACHE[key] = db
    return db
