"""Drill-string model parameters: the physical set, its dimensionless form, unit conversions.

The physical parameters (Table 1 of the seed, Nandakumar & Wiercigroch 2013) live in
``config/models/nandakumar2013.yaml``; ``rig.config.model.load_model`` reads and validates
such a file into :class:`PhysicalParams` (:meth:`PhysicalParams.from_mapping`). :meth:`PhysicalParams.dimensionless` gives the :class:`ModelParams`
that the simulation (``sim.model.simulate``) and the stability analysis use.

Scaling (reconstructed in ``MODEL.md``). With Table 1's values it gives psi = 13.894 and
beta = 1.5816; Table 1 prints 13.90 and 1.58 (its psi is 0.04 % above the value computed here)::

    omega_t = sqrt(Kt/I),  tau = omega_t t,  x = U/L,  L = 2 Kt/(a^2 eps),  phi = Phi
    beta = sqrt(Ka I/(M Kt)),  psi = xi a eps I/(M Kt)
    zeta = Ca/(2 sqrt(Ka M)),  kappa = Ct/(2 sqrt(Kt I))
    omega0 = Omega0/omega_t,  v0 = V0/(L omega_t),  v = v0/omega0

The dimensionless equations of motion (Eqs 6-9 divided through) are::

    x''   + 2 zeta beta x' + beta^2 (x - v0 tau) = w0 - psi d H(phi') H(d) - wf H(x')
    phi'' + 2 kappa phi'   + (phi - omega0 tau)  =    -  d H(phi') H(d) - tf sgn(phi') H(x')

with d the total dimensionless depth of cut (sum over blades), wf = Wf I/(M Kt L) the
wear-flat friction force and tf = mu gamma a Wf/(2 Kt) its torque, Wf = sigma a l. Steady
drilling at (omega0, v) has depth of cut per revolution d0 = 2 pi v and needs the static load
w0 = psi d0 + wf (physically W0 = xi a eps d0 L + sigma a l).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from typing import Any

from sim.errors import ConfigError

BLADE_ANGLE_SUM_TOLERANCE_DEG = 1e-6

#: Key of a model parameter file -> attribute of PhysicalParams.
PARAMETER_KEYS: dict[str, str] = {
    "axial_stiffness_N_per_m": "Ka",
    "torsional_stiffness_Nm_per_rad": "Kt",
    "bha_mass_kg": "M_bha",
    "drill_pipe_mass_kg": "M_dp",
    "bha_inertia_kg_m2": "I_bha",
    "drill_pipe_inertia_kg_m2": "I_dp",
    "drill_pipe_lumped_fraction": "lumped_fraction",
    "bit_radius_m": "a",
    "wear_flat_length_m": "l",
    "rock_intrinsic_specific_energy_Pa": "eps",
    "contact_pressure_Pa": "sigma",
    "friction_coefficient": "mu",
    "cutter_inclination": "xi",
    "cutter_orientation_gamma": "gamma",
    "axial_damping_ratio": "zeta",
    "torsional_damping_ratio": "kappa",
}


def validate_blade_angles_deg(
    angles_deg: object, file: object = "<blade angles>", key: str = "blade_angles_deg"
) -> tuple[float, ...]:
    """Check blade angles (degrees, each > 0, summing to 360) and return them in radians.

    Raises :class:`ConfigError` naming ``file`` and ``key`` otherwise.
    """
    expected = "a list of at least one angle in degrees, each > 0, summing to 360"
    if isinstance(angles_deg, (str, bytes)) or not isinstance(angles_deg, Sequence):
        raise ConfigError(file, key, expected, angles_deg)
    if len(angles_deg) == 0:
        raise ConfigError(file, key, expected, list(angles_deg))
    values: list[float] = []
    for i, a in enumerate(angles_deg):
        if isinstance(a, bool) or not isinstance(a, (int, float)) or not math.isfinite(a):
            raise ConfigError(file, f"{key}[{i}]", "a finite number of degrees", a)
        if a <= 0:
            raise ConfigError(file, f"{key}[{i}]", "an angle > 0 degrees", a)
        values.append(float(a))
    total = math.fsum(values)
    if abs(total - 360.0) > BLADE_ANGLE_SUM_TOLERANCE_DEG:
        raise ConfigError(file, key, "angles summing to 360 degrees", f"{values} (sum {total:g})")
    return tuple(math.radians(a) for a in values)


def uniform_blade_angles_rad(n: int) -> tuple[float, ...]:
    """``n`` equal blade angles 2 pi / n (exactly equal floats)."""
    return (2.0 * math.pi / n,) * n


def parse_blade_angles_deg(text: str, source: str = "--blades-deg") -> tuple[float, ...]:
    """Parse ``"A,B,..."`` (degrees) as from the command line; return radians, validated."""
    try:
        values = [float(part) for part in text.split(",") if part.strip() != ""]
    except ValueError as err:
        raise ConfigError(source, "blade angles", "comma-separated degrees, e.g. 60,80,70,75,75",
                          text) from err
    return validate_blade_angles_deg(values, source, "blade angles")


@dataclass(frozen=True)
class ModelParams:
    """Dimensionless parameters of the drill-string model (see the module docstring).

    ``blade_angles_rad[i]`` is the angle by which blade i trails its predecessor (blade i-1,
    blade 0 trails the last one); they sum to 2 pi. Uniform blades: n equal angles.
    ``wear_flat_force`` (wf) and ``wear_flat_torque`` (tf) are the dimensionless wear-flat
    friction force and torque of the nonlinear model.
    """

    beta: float
    psi: float
    zeta: float
    kappa: float
    blade_angles_rad: tuple[float, ...]
    wear_flat_force: float = 0.0
    wear_flat_torque: float = 0.0

    @property
    def n(self) -> int:
        """Number of blades."""
        return len(self.blade_angles_rad)

    @property
    def is_uniform(self) -> bool:
        """True when all blade angles are equal."""
        return len(set(self.blade_angles_rad)) == 1

    def with_blades(self, angles_deg: Sequence[float] | int) -> ModelParams:
        """The same model with other blades: a count (uniform) or angles in degrees."""
        return replace(self, blade_angles_rad=_blades_rad(angles_deg))

    def steady_depth_of_cut(self, v: float) -> float:
        """Steady dimensionless depth of cut per revolution, 2 pi v."""
        return 2.0 * math.pi * v

    def steady_load(self, v: float) -> float:
        """Static axial load w0 that sustains steady drilling at v: psi 2 pi v + wf."""
        return self.psi * self.steady_depth_of_cut(v) + self.wear_flat_force

    def steady_torque(self, v: float) -> float:
        """Steady dimensionless torque on bit: 2 pi v + tf."""
        return self.steady_depth_of_cut(v) + self.wear_flat_torque


def _blades_rad(angles_deg: Sequence[float] | int) -> tuple[float, ...]:
    if isinstance(angles_deg, bool):
        raise ConfigError("<blades>", "blades", "an integer >= 1 or a list of angles", angles_deg)
    if isinstance(angles_deg, int):
        if angles_deg < 1:
            raise ConfigError("<blades>", "blades", "an integer >= 1", angles_deg)
        return uniform_blade_angles_rad(angles_deg)
    return validate_blade_angles_deg(list(angles_deg), "<blades>", "blade_angles_deg")


@dataclass(frozen=True)
class OperatingPoint:
    """A drilling operating point in physical units."""

    rpm: float
    wob_kN: float
    rop_m_per_h: float
    depth_of_cut_mm_per_rev: float

    def as_dict(self) -> dict[str, float]:
        return {
            "rpm": self.rpm,
            "wob_kN": self.wob_kN,
            "rop_m_per_h": self.rop_m_per_h,
            "depth_of_cut_mm_per_rev": self.depth_of_cut_mm_per_rev,
        }


@dataclass(frozen=True)
class PhysicalParams:
    """Physical parameters of the lumped axial-torsional drill-string model (SI units)."""

    Ka: float  # axial stiffness, N/m
    Kt: float  # torsional stiffness, N m/rad
    M_bha: float  # kg
    M_dp: float  # kg
    I_bha: float  # kg m^2
    I_dp: float  # kg m^2
    lumped_fraction: float  # fraction of the pipe lumped with the BHA
    a: float  # bit radius, m
    l: float  # total wear-flat length, m  # noqa: E741 (the paper's symbol)
    eps: float  # rock intrinsic specific energy, Pa
    sigma: float  # wear-flat contact pressure, Pa
    mu: float  # friction coefficient
    xi: float  # cutter inclination coefficient
    gamma: float  # cutter orientation (bit geometry) factor
    zeta: float  # axial damping ratio
    kappa: float  # torsional damping ratio
    blade_angles_rad: tuple[float, ...]
    source_file: str = "<memory>"
    notes: Mapping[str, str] = field(default_factory=dict, compare=False)

    @property
    def M(self) -> float:
        """Lumped axial mass, kg (BHA + fraction of the pipe)."""
        return self.M_bha + self.lumped_fraction * self.M_dp

    @property
    def I(self) -> float:  # noqa: E743 (the paper's symbol)
        """Lumped polar moment of inertia, kg m^2."""
        return self.I_bha + self.lumped_fraction * self.I_dp

    @property
    def omega_t(self) -> float:
        """Time scale: torsional natural frequency sqrt(Kt/I), rad/s."""
        return math.sqrt(self.Kt / self.I)

    @property
    def L(self) -> float:
        """Length scale 2 Kt/(a^2 eps), m."""
        return 2.0 * self.Kt / (self.a**2 * self.eps)

    @property
    def Ca(self) -> float:
        """Axial viscous damping, N s/m."""
        return 2.0 * self.zeta * math.sqrt(self.Ka * self.M)

    @property
    def Ct(self) -> float:
        """Torsional viscous damping, N m s/rad."""
        return 2.0 * self.kappa * math.sqrt(self.Kt * self.I)

    @property
    def wear_flat_force_N(self) -> float:
        """Wear-flat friction (contact) force Wf = sigma a l, N."""
        return self.sigma * self.a * self.l

    @property
    def wear_flat_torque_Nm(self) -> float:
        """Wear-flat friction torque mu gamma a Wf / 2, N m."""
        return self.mu * self.gamma * self.a * self.wear_flat_force_N / 2.0

    @property
    def force_scale_N(self) -> float:
        """Physical force of one dimensionless axial force unit: M Kt L / I."""
        return self.M * self.Kt * self.L / self.I

    def dimensionless(self) -> ModelParams:
        """The dimensionless parameter set of the module docstring."""
        return ModelParams(
            beta=math.sqrt(self.Ka * self.I / (self.M * self.Kt)),
            psi=self.xi * self.a * self.eps * self.I / (self.M * self.Kt),
            zeta=self.zeta,
            kappa=self.kappa,
            blade_angles_rad=self.blade_angles_rad,
            wear_flat_force=self.wear_flat_force_N / self.force_scale_N,
            wear_flat_torque=self.wear_flat_torque_Nm / self.Kt,
        )

    def with_blades(self, angles_deg: Sequence[float] | int) -> PhysicalParams:
        """The same model with other blades: a count (uniform) or angles in degrees."""
        return replace(self, blade_angles_rad=_blades_rad(angles_deg))

    @classmethod
    def from_mapping(cls, values: Mapping[str, Any], source_file: str = "<memory>",
                     notes: Mapping[str, str] | None = None) -> PhysicalParams:
        """From the validated values of a model file (keys as in the file, SI units):
        ``blades`` (a count) or ``blade_angles_deg`` give the blade angles."""
        fields = {attr: float(values[key]) for key, attr in PARAMETER_KEYS.items()}
        blades = values["blades"] if "blades" in values else values["blade_angles_deg"]
        return cls(**fields, blade_angles_rad=_blades_rad(blades), source_file=source_file,
                   notes=dict(notes or {}))


def to_physical(params: PhysicalParams, omega0: float, v: float) -> OperatingPoint:
    """Dimensionless operating point (omega0, v) -> rpm, WOB kN, ROP m/h, depth of cut mm/rev."""
    omega_rad_s = omega0 * params.omega_t
    v0 = v * omega0
    rop_m_s = v0 * params.L * params.omega_t
    depth_m = 2.0 * math.pi * v * params.L
    wob_N = params.xi * params.a * params.eps * depth_m + params.wear_flat_force_N
    return OperatingPoint(
        rpm=omega_rad_s * 60.0 / (2.0 * math.pi),
        wob_kN=wob_N / 1e3,
        rop_m_per_h=rop_m_s * 3600.0,
        depth_of_cut_mm_per_rev=depth_m * 1e3,
    )


def from_physical(
    params: PhysicalParams,
    rpm: float,
    wob_kN: float | None = None,
    rop_m_per_h: float | None = None,
    depth_of_cut_mm_per_rev: float | None = None,
) -> tuple[float, float]:
    """Physical operating point -> (omega0, v); give rpm and exactly one of WOB, ROP, depth."""
    given = [x is not None for x in (wob_kN, rop_m_per_h, depth_of_cut_mm_per_rev)]
    if sum(given) != 1:
        raise ValueError("give exactly one of wob_kN, rop_m_per_h, depth_of_cut_mm_per_rev")
    omega0 = rpm * 2.0 * math.pi / 60.0 / params.omega_t
    if wob_kN is not None:
        cutting_N = wob_kN * 1e3 - params.wear_flat_force_N
        depth_m = cutting_N / (params.xi * params.a * params.eps)
    elif rop_m_per_h is not None:
        if omega0 == 0.0:
            raise ValueError("rpm must be non-zero to convert a rate of penetration")
        depth_m = (rop_m_per_h / 3600.0) * 2.0 * math.pi / (omega0 * params.omega_t)
    else:
        assert depth_of_cut_mm_per_rev is not None
        depth_m = depth_of_cut_mm_per_rev * 1e-3
    v = depth_m / (2.0 * math.pi * params.L)
    return omega0, v
