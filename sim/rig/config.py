"""The simulated plant's parameters (``config/sim.yaml``) and the rig calibration it needs.

The plant file holds the physics of the simulated rig; calibration, limits and the WOB disk
catalogue come from the rig configuration (``config/rig.yaml``), so the simulator and the
drivers read the same numbers. Both arrive as mappings that the application validated
(``rig.config``: ``sim`` reads no file and does not check them again); this module only turns
them into SI parameters.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from sim.model import _kernel_bitrock as bitrock
from sim.model.plant import PlantConfiguration

GRAVITY_M_PER_S2 = 9.80665
RPM_TO_RAD_S = 2.0 * math.pi / 60.0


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
        """From a validated rig.yaml mapping."""
        cal, wob = rig_config["calibration"], rig_config["wob"]
        dyn, lvdt, eddy, load = (cal[k] for k in ("dynamometer", "lvdt", "eddy_probes",
                                                  "load_cell"))
        return cls(
            fx_pC_per_N=float(dyn["fx_pC_per_N"]),
            fy_pC_per_N=float(dyn["fy_pC_per_N"]),
            fz_pC_per_N=float(dyn["fz_pC_per_N"]),
            mz_pC_per_Nm=float(dyn["mz_pC_per_Nm"]),
            amplifier_range_pC=float(dyn["amplifier_range_pC"]),
            top_counts_per_rev=int(cal["top_encoder"]["counts_per_rev"]),
            bottom_counts_per_rev=int(cal["bottom_encoder"]["counts_per_rev"]),
            lvdt_gain_m_per_V=float(lvdt["gain_m_per_V"]),
            lvdt_offset_m=float(lvdt["offset_m"]),
            eddy_x_gain_m_per_V=float(eddy["x_gain_m_per_V"]),
            eddy_x_offset_m=float(eddy["x_offset_m"]),
            eddy_y_gain_m_per_V=float(eddy["y_gain_m_per_V"]),
            eddy_y_offset_m=float(eddy["y_offset_m"]),
            load_gain_N_per_mV=float(load["gain_N_per_mV"]),
            load_offset_N=float(load["offset_N"]),
            bha_weight_N=float(wob["bha_weight_N"]),
            disks_N=tuple(float(d) for d in wob["disks_N"]),
            tob_limit_Nm=float(rig_config["limits"]["tob_Nm"]),
            device_names=tuple(str(k) for k in rig_config["devices"]),
        )

    def stack_weight_N(self, n_disks: int) -> float:
        """Dead weight on the bit with ``n_disks`` disks on the BHA."""
        return self.bha_weight_N + sum(self.disks_N[:n_disks])


@dataclass(frozen=True, slots=True)
class PlantParams:
    """The physical parameters of the simulated plant (SI units)."""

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
        """From a validated sim.yaml mapping: unit conversions only."""
        t, m, sh, bit, rock = (raw[k] for k in ("time", "motor", "shaft", "bit", "rock"))
        tc, lat, sen = raw["torque_characteristic"], raw["lateral"], raw["sensors"]
        dyn, drift = sen["dynamometer"], sen["dynamometer"]["drift_pC_per_s"]
        return cls(
            file=str(raw.get("_file", "sim.yaml")),
            substep_s=float(t["substep_s"]),
            substeps_per_tick=round(t["tick_s"] / t["substep_s"]),
            motor_inertia=float(m["inertia_kg_m2"]),
            max_speed_rad_s=m["max_speed_rpm"] * RPM_TO_RAD_S,
            max_torque_Nm=float(m["max_torque_Nm"]),
            max_accel_rad_s2=m["max_accel_rpm_per_s"] * RPM_TO_RAD_S,
            quick_stop_decel_rad_s2=m["quick_stop_decel_rpm_per_s"] * RPM_TO_RAD_S,
            speed_kp=float(m["speed_kp_Nm_s_per_rad"]),
            speed_ki=float(m["speed_ki_Nm_per_rad"]),
            watchdog_timeout_s=float(m["watchdog_timeout_s"]),
            motor_viscous=float(m["viscous_loss_Nm_s_per_rad"]),
            flexible=sh["kind"] == "flexible",
            pipe_inertia=float(sh["pipe_inertia_kg_m2"]),
            shaft_stiffness=float(sh["flexible"]["stiffness_Nm_per_rad"]),
            shaft_damping=float(sh["flexible"]["damping_Nm_s_per_rad"]),
            bha_inertia=float(raw["bha"]["inertia_kg_m2"]),
            disk_inertia=float(raw["bha"]["disk_inertia_kg_m2"]),
            bit_radius_m=float(bit["radius_m"]),
            blade_spacing_rad=tuple(math.radians(a) for a in bit["blade_spacing_deg"]),
            profile_cells=int(bit["profile_cells"]),
            eps_Pa=float(rock["intrinsic_specific_energy_Pa"]),
            xi=float(rock["cutter_inclination"]),
            sigma_Pa=float(rock["contact_strength_Pa"]),
            wear_flat_m=float(rock["wear_flat_length_m"]),
            mu=float(rock["friction_coefficient"]),
            gamma=float(rock["cutter_orientation_gamma"]),
            contact_damping=float(rock["contact_damping_N_s_per_m"]),
            mean_rop_filter_s=float(rock["mean_rop_filter_s"]),
            heterogeneity=float(rock["heterogeneity"]),
            heterogeneity_time_s=float(rock["heterogeneity_time_s"]),
            stribeck_dmu=float(tc["stribeck_dmu"]),
            stribeck_speed=float(tc["stribeck_speed_rad_s"]),
            stribeck_exponent=float(tc["stribeck_exponent"]),
            viscous_coefficient=float(tc["viscous_coefficient_s_per_rad"]),
            spindle_initial_m=float(raw["spindle"]["initial_position_m"]),
            lat_cx=float(lat["centre_x_m"]),
            lat_cy=float(lat["centre_y_m"]),
            lat_eccentricity=float(lat["imbalance_eccentricity_m"]),
            lat_wn=float(lat["natural_frequency_rad_s"]),
            lat_zeta=float(lat["damping_ratio"]),
            lat_clearance=float(lat["clearance_m"]),
            lat_compliance=float(lat["compliance_m_per_N"]),
            load_filter_s=float(raw["load_cell"]["filter_s"]),
            noise_fx=float(dyn["fx_noise_N"]),
            noise_fy=float(dyn["fy_noise_N"]),
            noise_fz=float(dyn["fz_noise_N"]),
            noise_mz=float(dyn["mz_noise_Nm"]),
            drift_fx=float(drift["fx"]),
            drift_fy=float(drift["fy"]),
            drift_fz=float(drift["fz"]),
            drift_mz=float(drift["mz"]),
            noise_enc_speed=float(sen["encoders"]["speed_noise_rad_s"]),
            noise_eddy_V=float(sen["eddy_probes"]["noise_V"]),
            noise_lvdt_V=float(sen["lvdt"]["noise_V"]),
            noise_load_mV=float(sen["load_cell"]["noise_mV"]),
            noise_motor_rpm=float(sen["motor"]["speed_noise_rpm"]),
            noise_motor_Nm=float(sen["motor"]["torque_noise_Nm"]),
            initial_stack=int(raw["initial_stack"]),
        )

    def plant_configuration(self) -> PlantConfiguration:
        """This rig as a configuration of the one plant (``sim.model.plant``).

        Dead weight and no axial spring (the spindle follows the string), contact damping
        about the mean rate of penetration, the motor an inertia driven by the drive's torque
        (flexible shaft: stiffness and damping of the twist rate between it and the BHA;
        rigid: motor, pipe and BHA one inertia with the motor's viscous loss), and the named
        cutting-face friction term. The axial mass and the BHA's inertia depend on the disk
        stack: ``sim.rig.kernel`` sets them (and the drive torque) as inputs every substep.
        """
        a = self.bit_radius_m
        wf = self.wear_flat_capacity_N
        flexible = self.flexible
        return PlantConfiguration(
            mass=1.0, axial_stiffness=0.0, axial_damping=self.contact_damping, bit_inertia=1.0,
            torsional_stiffness=self.shaft_stiffness if flexible else 0.0,
            twist_damping=self.shaft_damping if flexible else 0.0,
            bit_damping=0.0 if flexible else self.motor_viscous,
            top="driven" if flexible else "rigid",
            top_inertia=self.motor_inertia + self.pipe_inertia,
            top_damping=self.motor_viscous if flexible else 0.0,
            cutting_force_per_depth=bitrock.cutting_force(1.0, a, self.eps_Pa, self.xi),
            cutting_torque_per_depth=bitrock.cutting_torque(1.0, a, self.eps_Pa),
            wear_flat_force=wf,
            wear_flat_torque=bitrock.wear_flat_torque(wf, a, self.mu, self.gamma),
            face_friction_per_force=bitrock.cutting_face_lever(a, self.gamma),
            face_dmu=self.stribeck_dmu, face_speed=self.stribeck_speed,
            face_exponent=self.stribeck_exponent, face_viscous=self.viscous_coefficient,
        )

    def steady_tob_Nm(self, wob_N: float, speed_rad_s: float) -> float:
        """Steady torque on bit of the bit-rock law (``sim.model._kernel_bitrock``) under a
        dead weight ``wob_N``: the wear flats carry up to sigma a l, the cutters the rest."""
        a = self.bit_radius_m
        contact = min(wob_N, self.wear_flat_capacity_N)
        cutting = max(wob_N - self.wear_flat_capacity_N, 0.0)
        return (
            bitrock.cutting_torque(self.steady_depth_of_cut_m(wob_N), a, self.eps_Pa)
            + bitrock.wear_flat_torque(contact, a, self.mu, self.gamma)
            + bitrock.cutting_face_torque(cutting, speed_rad_s, a, self.gamma,
                                          self.stribeck_dmu, self.stribeck_speed,
                                          self.stribeck_exponent, self.viscous_coefficient)
        )

    def steady_depth_of_cut_m(self, wob_N: float) -> float:
        """Depth of cut per revolution in steady drilling (all blades together)."""
        cutting = max(wob_N - self.wear_flat_capacity_N, 0.0)
        return cutting / (self.xi * self.eps_Pa * self.bit_radius_m)
