"""Loading and validating the simulated plant's configuration (``config/sim.yaml``).

The plant file holds the physics of the simulated rig; calibration, limits and the WOB disk
catalogue come from the rig configuration (``config/rig.yaml``, handed in as a dict), so the
simulator and the drivers read the same numbers. Every invalid value raises
:class:`sim.errors.ConfigError` naming the file, the key path, what was expected and what was
found.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from sim.errors import ConfigError

DEFAULT_PLANT_PATH = Path(__file__).resolve().parents[2] / "config" / "sim.yaml"

SHAFT_KINDS = ("rigid", "flexible")
GRAVITY_M_PER_S2 = 9.80665


def load_plant_config(path: str | Path | None = None) -> dict[str, Any]:
    """Read ``config/sim.yaml`` (or ``path``) and return the validated mapping."""
    file = Path(path) if path is not None else DEFAULT_PLANT_PATH
    try:
        text = file.read_text(encoding="utf-8")
    except OSError as err:
        raise ConfigError(file, "(file)", "a readable YAML file", str(err)) from err
    try:
        raw = yaml.safe_load(text)
    except yaml.YAMLError as err:
        raise ConfigError(file, "(file)", "valid YAML", str(err).splitlines()[0]) from err
    if not isinstance(raw, dict):
        raise ConfigError(file, "(top level)", "a mapping", type(raw).__name__)
    raw.setdefault("_file", str(file))
    PlantParams.from_config(raw)  # validate now
    return raw


class _Reader:
    """Typed access to a nested mapping with errors that name file and key path."""

    def __init__(self, raw: Mapping[str, Any], file: str) -> None:
        self.raw = raw
        self.file = file

    def node(self, path: str) -> Any:
        node: Any = self.raw
        for part in path.split("."):
            if not isinstance(node, Mapping) or part not in node:
                raise ConfigError(self.file, path, "a value (key missing)", None)
            node = node[part]
        return node

    def number(
        self,
        path: str,
        *,
        minimum: float | None = None,
        maximum: float | None = None,
        positive: bool = False,
    ) -> float:
        value = self.node(path)
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            raise ConfigError(self.file, path, "a finite number", value)
        if positive and value <= 0:
            raise ConfigError(self.file, path, "a number > 0", value)
        if minimum is not None and value < minimum:
            raise ConfigError(self.file, path, f"a number >= {minimum}", value)
        if maximum is not None and value > maximum:
            raise ConfigError(self.file, path, f"a number <= {maximum}", value)
        return float(value)

    def integer(self, path: str, *, minimum: int) -> int:
        value = self.node(path)
        if isinstance(value, bool) or not isinstance(value, int) or value < minimum:
            raise ConfigError(self.file, path, f"an integer >= {minimum}", value)
        return int(value)

    def choice(self, path: str, choices: tuple[str, ...]) -> str:
        value = self.node(path)
        if value not in choices:
            raise ConfigError(self.file, path, f"one of {', '.join(choices)}", value)
        return str(value)


def _power_of_two(r: _Reader, path: str) -> int:
    value = r.integer(path, minimum=8)
    if value & (value - 1):
        raise ConfigError(r.file, path, "a power of two >= 8 (the model's profile grid)", value)
    return value


@dataclass(frozen=True, slots=True)
class RigCalibration:
    """The parts of ``rig.yaml`` the simulated devices need (raw device units <-> SI)."""

    fx_pC_per_N: float
    fy_pC_per_N: float
    fz_pC_per_N: float
    mz_pC_per_Nm: float
    amplifier_range_pC: float
    top_counts_per_rev: int
    bottom_counts_per_rev: int
    lvdt_gain_m_per_V: float
    lvdt_offset_m: float
    eddy_x_gain_m_per_V: float
    eddy_x_offset_m: float
    eddy_y_gain_m_per_V: float
    eddy_y_offset_m: float
    load_gain_N_per_mV: float
    load_offset_N: float
    bha_weight_N: float
    disks_N: tuple[float, ...]
    tob_limit_Nm: float
    device_names: tuple[str, ...]

    @classmethod
    def from_rig_config(cls, rig_config: Mapping[str, Any]) -> RigCalibration:
        file = str(rig_config.get("_file", "rig.yaml"))
        r = _Reader(rig_config, file)
        disks = r.node("wob.disks_N")
        if not isinstance(disks, list) or not all(
            isinstance(d, (int, float)) and not isinstance(d, bool) and d > 0 for d in disks
        ):
            raise ConfigError(file, "wob.disks_N", "a list of positive weights in N", disks)
        devices = r.node("devices")
        if not isinstance(devices, Mapping):
            raise ConfigError(file, "devices", "a mapping of device names", devices)
        sat = r.number("calibration.dynamometer.amplifier_range_pC", positive=True)

        def nonzero(path: str) -> float:
            value = r.number(path)
            if value == 0:
                raise ConfigError(file, path, "a non-zero number", value)
            return value

        return cls(
            fx_pC_per_N=nonzero("calibration.dynamometer.fx_pC_per_N"),
            fy_pC_per_N=nonzero("calibration.dynamometer.fy_pC_per_N"),
            fz_pC_per_N=nonzero("calibration.dynamometer.fz_pC_per_N"),
            mz_pC_per_Nm=nonzero("calibration.dynamometer.mz_pC_per_Nm"),
            amplifier_range_pC=sat,
            top_counts_per_rev=r.integer("calibration.top_encoder.counts_per_rev", minimum=1),
            bottom_counts_per_rev=r.integer("calibration.bottom_encoder.counts_per_rev", minimum=1),
            lvdt_gain_m_per_V=nonzero("calibration.lvdt.gain_m_per_V"),
            lvdt_offset_m=r.number("calibration.lvdt.offset_m"),
            eddy_x_gain_m_per_V=nonzero("calibration.eddy_probes.x_gain_m_per_V"),
            eddy_x_offset_m=r.number("calibration.eddy_probes.x_offset_m"),
            eddy_y_gain_m_per_V=nonzero("calibration.eddy_probes.y_gain_m_per_V"),
            eddy_y_offset_m=r.number("calibration.eddy_probes.y_offset_m"),
            load_gain_N_per_mV=nonzero("calibration.load_cell.gain_N_per_mV"),
            load_offset_N=r.number("calibration.load_cell.offset_N"),
            bha_weight_N=r.number("wob.bha_weight_N", positive=True),
            disks_N=tuple(float(d) for d in disks),
            tob_limit_Nm=r.number("limits.tob_Nm", positive=True),
            device_names=tuple(str(k) for k in devices),
        )

    def stack_weight_N(self, n_disks: int) -> float:
        """Dead weight on the bit with ``n_disks`` disks on the BHA."""
        return self.bha_weight_N + sum(self.disks_N[:n_disks])


@dataclass(frozen=True, slots=True)
class PlantParams:
    """The validated physical parameters of the simulated plant (SI units)."""

    file: str
    substep_s: float
    substeps_per_tick: int
    motor_inertia: float
    max_speed_rad_s: float
    max_torque_Nm: float
    max_accel_rad_s2: float
    quick_stop_decel_rad_s2: float
    speed_kp: float
    speed_ki: float
    watchdog_timeout_s: float
    motor_viscous: float
    flexible: bool
    pipe_inertia: float
    shaft_stiffness: float
    shaft_damping: float
    bha_inertia: float
    disk_inertia: float
    bit_radius_m: float
    blade_spacing_rad: tuple[float, ...]
    profile_cells: int
    eps_Pa: float
    xi: float
    sigma_Pa: float
    wear_flat_m: float
    mu: float
    gamma: float
    contact_damping: float
    mean_rop_filter_s: float
    heterogeneity: float
    heterogeneity_time_s: float
    stribeck_dmu: float
    stribeck_speed: float
    stribeck_exponent: float
    viscous_coefficient: float
    stick_speed: float
    spindle_initial_m: float
    lat_cx: float
    lat_cy: float
    lat_eccentricity: float
    lat_wn: float
    lat_zeta: float
    lat_clearance: float
    lat_compliance: float
    load_filter_s: float
    noise_fx: float
    noise_fy: float
    noise_fz: float
    noise_mz: float
    drift_fx: float
    drift_fy: float
    drift_fz: float
    drift_mz: float
    noise_enc_speed: float
    noise_eddy_V: float
    noise_lvdt_V: float
    noise_load_mV: float
    noise_motor_rpm: float
    noise_motor_Nm: float
    initial_stack: int

    @property
    def wear_flat_capacity_N(self) -> float:
        """Largest load the wear flats carry before the cutters bite: sigma a l."""
        return self.sigma_Pa * self.bit_radius_m * self.wear_flat_m

    @classmethod
    def from_config(cls, raw: Mapping[str, Any]) -> PlantParams:
        file = str(raw.get("_file", DEFAULT_PLANT_PATH))
        r = _Reader(raw, file)
        substep = r.number("time.substep_s", positive=True, maximum=0.001)
        tick = r.number("time.tick_s", positive=True)
        ratio = tick / substep
        if abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
            raise ConfigError(file, "time.tick_s", "an integer multiple of time.substep_s", tick)
        if abs(tick - 0.001) > 1e-12:
            raise ConfigError(file, "time.tick_s", "0.001 (the DBC cycle times are in ms)", tick)
        rpm = 2.0 * math.pi / 60.0
        spacing = r.node("bit.blade_spacing_deg")
        if (
            not isinstance(spacing, list)
            or len(spacing) < 1
            or not all(isinstance(a, (int, float)) and not isinstance(a, bool) and a > 0 for a in spacing)
        ):
            raise ConfigError(file, "bit.blade_spacing_deg", "a list of positive angles in deg", spacing)
        if abs(sum(spacing) - 360.0) > 1e-6:
            raise ConfigError(
                file, "bit.blade_spacing_deg", "angles summing to 360 deg",
                f"{spacing} (sum {sum(spacing)})",
            )
        kind = r.choice("shaft.kind", SHAFT_KINDS)
        drift = r.node("sensors.dynamometer.drift_pC_per_s")
        if not isinstance(drift, Mapping):
            raise ConfigError(file, "sensors.dynamometer.drift_pC_per_s", "a mapping fx/fy/fz/mz", drift)
        return cls(
            file=file,
            substep_s=substep,
            substeps_per_tick=round(ratio),
            motor_inertia=r.number("motor.inertia_kg_m2", positive=True),
            max_speed_rad_s=r.number("motor.max_speed_rpm", positive=True) * rpm,
            max_torque_Nm=r.number("motor.max_torque_Nm", positive=True),
            max_accel_rad_s2=r.number("motor.max_accel_rpm_per_s", positive=True) * rpm,
            quick_stop_decel_rad_s2=r.number("motor.quick_stop_decel_rpm_per_s", positive=True) * rpm,
            speed_kp=r.number("motor.speed_kp_Nm_s_per_rad", positive=True),
            speed_ki=r.number("motor.speed_ki_Nm_per_rad", minimum=0.0),
            watchdog_timeout_s=r.number("motor.watchdog_timeout_s", positive=True),
            motor_viscous=r.number("motor.viscous_loss_Nm_s_per_rad", minimum=0.0),
            flexible=kind == "flexible",
            pipe_inertia=r.number("shaft.pipe_inertia_kg_m2", minimum=0.0),
            shaft_stiffness=r.number("shaft.flexible.stiffness_Nm_per_rad", positive=True),
            shaft_damping=r.number("shaft.flexible.damping_Nm_s_per_rad", minimum=0.0),
            bha_inertia=r.number("bha.inertia_kg_m2", positive=True),
            disk_inertia=r.number("bha.disk_inertia_kg_m2", minimum=0.0),
            bit_radius_m=r.number("bit.radius_m", positive=True),
            blade_spacing_rad=tuple(math.radians(a) for a in spacing),
            profile_cells=_power_of_two(r, "bit.profile_cells"),
            eps_Pa=r.number("rock.intrinsic_specific_energy_Pa", positive=True),
            xi=r.number("rock.cutter_inclination", positive=True),
            sigma_Pa=r.number("rock.contact_strength_Pa", minimum=0.0),
            wear_flat_m=r.number("rock.wear_flat_length_m", minimum=0.0),
            mu=r.number("rock.friction_coefficient", minimum=0.0),
            gamma=r.number("rock.cutter_orientation_gamma", positive=True),
            contact_damping=r.number("rock.contact_damping_N_s_per_m", minimum=0.0),
            mean_rop_filter_s=r.number("rock.mean_rop_filter_s", positive=True),
            heterogeneity=r.number("rock.heterogeneity", minimum=0.0, maximum=0.5),
            heterogeneity_time_s=r.number("rock.heterogeneity_time_s", minimum=0.002),
            stribeck_dmu=r.number("torque_characteristic.stribeck_dmu", minimum=0.0),
            stribeck_speed=r.number("torque_characteristic.stribeck_speed_rad_s", positive=True),
            stribeck_exponent=r.number("torque_characteristic.stribeck_exponent", positive=True),
            viscous_coefficient=r.number(
                "torque_characteristic.viscous_coefficient_s_per_rad", minimum=0.0
            ),
            stick_speed=r.number("torque_characteristic.stick_speed_rad_s", positive=True),
            spindle_initial_m=r.number("spindle.initial_position_m", minimum=0.0),
            lat_cx=r.number("lateral.centre_x_m"),
            lat_cy=r.number("lateral.centre_y_m"),
            lat_eccentricity=r.number("lateral.imbalance_eccentricity_m", minimum=0.0),
            lat_wn=r.number("lateral.natural_frequency_rad_s", positive=True),
            lat_zeta=r.number("lateral.damping_ratio", positive=True),
            lat_clearance=r.number("lateral.clearance_m", positive=True),
            lat_compliance=r.number("lateral.compliance_m_per_N", minimum=0.0),
            load_filter_s=r.number("load_cell.filter_s", positive=True),
            noise_fx=r.number("sensors.dynamometer.fx_noise_N", minimum=0.0),
            noise_fy=r.number("sensors.dynamometer.fy_noise_N", minimum=0.0),
            noise_fz=r.number("sensors.dynamometer.fz_noise_N", minimum=0.0),
            noise_mz=r.number("sensors.dynamometer.mz_noise_Nm", minimum=0.0),
            drift_fx=r.number("sensors.dynamometer.drift_pC_per_s.fx"),
            drift_fy=r.number("sensors.dynamometer.drift_pC_per_s.fy"),
            drift_fz=r.number("sensors.dynamometer.drift_pC_per_s.fz"),
            drift_mz=r.number("sensors.dynamometer.drift_pC_per_s.mz"),
            noise_enc_speed=r.number("sensors.encoders.speed_noise_rad_s", minimum=0.0),
            noise_eddy_V=r.number("sensors.eddy_probes.noise_V", minimum=0.0),
            noise_lvdt_V=r.number("sensors.lvdt.noise_V", minimum=0.0),
            noise_load_mV=r.number("sensors.load_cell.noise_mV", minimum=0.0),
            noise_motor_rpm=r.number("sensors.motor.speed_noise_rpm", minimum=0.0),
            noise_motor_Nm=r.number("sensors.motor.torque_noise_Nm", minimum=0.0),
            initial_stack=r.integer("initial_stack", minimum=0),
        )

    def steady_tob_Nm(self, wob_N: float, speed_rad_s: float) -> float:
        """Closed-form steady torque on bit of the documented characteristic (see sim.yaml)."""
        a = self.bit_radius_m
        contact = min(wob_N, self.wear_flat_capacity_N)
        cutting = max(wob_N - self.wear_flat_capacity_N, 0.0)
        w = abs(speed_rad_s)
        rate = self.stribeck_dmu * math.exp(-((w / self.stribeck_speed) ** self.stribeck_exponent))
        rate += self.viscous_coefficient * w
        return (
            a * cutting / (2.0 * self.xi)
            + self.mu * self.gamma * a * contact / 2.0
            + self.gamma * a * cutting / 2.0 * rate
        )

    def steady_depth_of_cut_m(self, wob_N: float) -> float:
        """Depth of cut per revolution in steady drilling (all blades together)."""
        cutting = max(wob_N - self.wear_flat_capacity_N, 0.0)
        return cutting / (self.xi * self.eps_Pa * self.bit_radius_m)
