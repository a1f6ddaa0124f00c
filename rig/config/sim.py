"""The simulated plant's file (``config/sim.yaml``) and fault files: models and loading.

``sim`` is a leaf: it reads no file. The rig validates sim.yaml here and hands the mapping
to :class:`sim.rig.SimulatedRig`, whose :class:`sim.rig.config.PlantParams` only converts
units. Fault entries are checked by the simulator's own fault rules
(:func:`sim.rig.faults.faults_from_config`, which also reads ``--fault`` specs).
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import AfterValidator, Field, model_validator

from rig.config.loader import (
    ConfigModel,
    Document,
    Integer,
    NonNegative,
    Number,
    Positive,
    fail,
    read_yaml,
    sim_rule,
    validate,
)
from rig.config.paths import DEFAULT_SIM_CONFIG
from sim.model.params import validate_blade_angles_deg
from sim.rig.faults import Fault, faults_from_config


def _power_of_two(value: int) -> int:
    if value < 8 or value & (value - 1):
        raise fail("a power of two >= 8 (the model's profile grid)", value)
    return value


BladeSpacing = Annotated[list[Number], sim_rule(lambda v: validate_blade_angles_deg(v, "", "x"))]
Faults = Annotated[list[Any], sim_rule(lambda v: faults_from_config(v, "", "x"))]


class _Time(ConfigModel):
    substep_s: Annotated[Number, Field(gt=0, le=0.001)]
    tick_s: Positive

    @model_validator(mode="after")
    def _grid(self) -> _Time:
        ratio = self.tick_s / self.substep_s
        if abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
            raise fail("an integer multiple of time.substep_s", self.tick_s, "tick_s")
        if abs(self.tick_s - 0.001) > 1e-12:
            raise fail("0.001 (the DBC cycle times are in ms)", self.tick_s, "tick_s")
        return self


class _Motor(ConfigModel):
    inertia_kg_m2: Positive
    max_speed_rpm: Positive
    max_torque_Nm: Positive
    max_accel_rpm_per_s: Positive
    quick_stop_decel_rpm_per_s: Positive
    speed_kp_Nm_s_per_rad: Positive
    speed_ki_Nm_per_rad: NonNegative
    watchdog_timeout_s: Positive
    viscous_loss_Nm_s_per_rad: NonNegative


class _Flexible(ConfigModel):
    stiffness_Nm_per_rad: Positive
    damping_Nm_s_per_rad: NonNegative


class _Shaft(ConfigModel):
    kind: Literal["rigid", "flexible"]
    pipe_inertia_kg_m2: NonNegative
    flexible: _Flexible


class _Bha(ConfigModel):
    inertia_kg_m2: Positive
    disk_inertia_kg_m2: NonNegative


class _Bit(ConfigModel):
    radius_m: Positive
    blade_spacing_deg: BladeSpacing
    profile_cells: Annotated[Integer, AfterValidator(_power_of_two)]


class _Rock(ConfigModel):
    intrinsic_specific_energy_Pa: Positive
    cutter_inclination: Positive
    contact_strength_Pa: NonNegative
    wear_flat_length_m: NonNegative
    friction_coefficient: NonNegative
    cutter_orientation_gamma: Positive
    contact_damping_N_s_per_m: NonNegative
    mean_rop_filter_s: Positive
    heterogeneity: Annotated[Number, Field(ge=0, le=0.5)]
    heterogeneity_time_s: Annotated[Number, Field(ge=0.002)]


class _TorqueCharacteristic(ConfigModel):
    model: str = ""
    stribeck_dmu: NonNegative
    stribeck_speed_rad_s: Positive
    stribeck_exponent: Positive
    viscous_coefficient_s_per_rad: NonNegative


class _Spindle(ConfigModel):
    initial_position_m: NonNegative


class _Lateral(ConfigModel):
    centre_x_m: Number
    centre_y_m: Number
    imbalance_eccentricity_m: NonNegative
    natural_frequency_rad_s: Positive
    damping_ratio: Positive
    clearance_m: Positive
    compliance_m_per_N: NonNegative


class _LoadCell(ConfigModel):
    filter_s: Positive


class _Drift(ConfigModel):
    fx: Number
    fy: Number
    fz: Number
    mz: Number


class _DynamometerNoise(ConfigModel):
    fx_noise_N: NonNegative
    fy_noise_N: NonNegative
    fz_noise_N: NonNegative
    mz_noise_Nm: NonNegative
    drift_pC_per_s: _Drift
    fz_resonance_Hz: NonNegative = 0.0


class _Sensors(ConfigModel):
    class _Encoders(ConfigModel):
        speed_noise_rad_s: NonNegative

    class _Voltage(ConfigModel):
        noise_V: NonNegative

    class _LoadCellNoise(ConfigModel):
        noise_mV: NonNegative

    class _MotorNoise(ConfigModel):
        speed_noise_rpm: NonNegative
        torque_noise_Nm: NonNegative

    dynamometer: _DynamometerNoise
    encoders: _Encoders
    eddy_probes: _Voltage
    lvdt: _Voltage
    load_cell: _LoadCellNoise
    motor: _MotorNoise


class PlantFile(ConfigModel):
    """The shape of sim.yaml."""

    plant: str = ""
    time: _Time
    motor: _Motor
    shaft: _Shaft
    bha: _Bha
    bit: _Bit
    rock: _Rock
    torque_characteristic: _TorqueCharacteristic
    spindle: _Spindle
    lateral: _Lateral
    load_cell: _LoadCell
    sensors: _Sensors
    initial_stack: Annotated[Integer, Field(ge=0)]
    faults: Faults = []


def validate_plant_config(raw: Any, file: object = "<plant config>", *,
                          doc: Document | None = None) -> dict[str, Any]:
    """Validate a sim.yaml mapping; return it (with ``_file`` naming its source) for the sim."""
    data = {k: v for k, v in raw.items() if k != "_file"} if isinstance(raw, Mapping) else raw
    validate(PlantFile, data, file, doc=doc and Document(doc.file, data, doc.lines))
    out = dict(data)
    out["_file"] = str(file)
    return out


def load_plant_config(path: str | Path | None = None) -> dict[str, Any]:
    """Read ``config/sim.yaml`` (or ``path``) and return the validated mapping."""
    file = Path(path) if path is not None else DEFAULT_SIM_CONFIG
    doc = read_yaml(file)
    return validate_plant_config(doc.data, file, doc=doc)


class _FaultFile(ConfigModel):
    faults: Faults


def load_faults(path: str | Path) -> list[Fault]:
    """Faults from a YAML file: a ``faults:`` list (as in ``config/sim.yaml``) or a bare list."""
    doc = read_yaml(path)
    data = doc.data if isinstance(doc.data, Mapping) else {"faults": doc.data}
    lines = doc.lines if isinstance(doc.data, Mapping) else {
        ("faults", *k): v for k, v in doc.lines.items()}
    model = validate(_FaultFile, data, doc=Document(doc.file, data, lines))
    return faults_from_config(model.faults, doc.file)

