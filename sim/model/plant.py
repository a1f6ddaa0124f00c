"""Configurations of the one plant: the coefficients of the kernel's equations of motion.

``sim.model._kernel.rhs`` holds one set of equations of motion (written out in
``sim.model._kernel_layout``) and ``sim.model._kernel.run_steps`` the one integrator step
(RK4 with located stick, contact and wear-flat switches) for every plant of the project:

- the paper's model (seed Eqs 6-9, dimensionless, :meth:`PlantConfiguration.paper`): unit
  mass and inertia, axial spring beta^2 to a top descending at v0, damping of the bit speed
  (2 kappa phi', the seed's Ct Phi'), a top turning at a prescribed speed, no named term;
- the same in SI units (:meth:`PlantConfiguration.paper_si`, for the equivalence test);
- the simulated rig (``sim.rig.config.PlantParams.plant_configuration``): dead-weight WOB
  (no axial spring: the spindle follows the string), contact damping about the mean rate of
  penetration, a motor with inertia driven by the drive's torque and a flexible shaft
  (stiffness and damping of the twist rate) or a rigid one (motor, pipe and BHA one inertia),
  and the bit-rock law's named cutting-face friction term.

A configuration is plain numbers; :meth:`PlantConfiguration.fill` writes them into the
kernel's parameter vector (the inputs that change while running, e.g. the motor torque, are
the caller's to set).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np

from sim.model import _kernel_bitrock as bitrock
from sim.model import _kernel_layout as k
from sim.model.params import ModelParams, PhysicalParams

TopKind = Literal["prescribed", "driven", "rigid"]
_TOP_CODES = {"prescribed": k.TOP_PRESCRIBED, "driven": k.TOP_DRIVEN, "rigid": k.TOP_RIGID}


@dataclass(frozen=True, slots=True)
class PlantConfiguration:
    """Coefficients of the kernel's equations of motion (consistent units, see the module)."""

    mass: float
    axial_stiffness: float
    axial_damping: float
    bit_inertia: float
    torsional_stiffness: float
    twist_damping: float
    bit_damping: float
    top: TopKind
    cutting_force_per_depth: float
    cutting_torque_per_depth: float
    wear_flat_force: float
    wear_flat_torque: float
    top_inertia: float = 1.0
    top_damping: float = 0.0
    face_friction_per_force: float = 0.0
    face_dmu: float = 0.0
    face_speed: float = 1.0
    face_exponent: float = 1.0
    face_viscous: float = 0.0

    @classmethod
    def paper(cls, model: ModelParams) -> PlantConfiguration:
        """The paper's model, dimensionless (seed Eqs 6-9 in the form of ``sim.model.params``)."""
        return cls(
            mass=1.0, axial_stiffness=model.beta * model.beta,
            axial_damping=2.0 * model.zeta * model.beta, bit_inertia=1.0,
            torsional_stiffness=1.0, twist_damping=0.0, bit_damping=2.0 * model.kappa,
            top="prescribed", cutting_force_per_depth=model.psi, cutting_torque_per_depth=1.0,
            wear_flat_force=model.wear_flat_force, wear_flat_torque=model.wear_flat_torque,
        )

    @classmethod
    def paper_si(cls, phys: PhysicalParams) -> PlantConfiguration:
        """The paper's model in SI units (seed Eqs 6-9 as printed: M, Ca, Ka, I, Ct, Kt)."""
        wf = phys.wear_flat_force_N
        return cls(
            mass=phys.M, axial_stiffness=phys.Ka, axial_damping=phys.Ca, bit_inertia=phys.I,
            torsional_stiffness=phys.Kt, twist_damping=0.0, bit_damping=phys.Ct,
            top="prescribed",
            cutting_force_per_depth=bitrock.cutting_force(1.0, phys.a, phys.eps, phys.xi),
            cutting_torque_per_depth=bitrock.cutting_torque(1.0, phys.a, phys.eps),
            wear_flat_force=wf,
            wear_flat_torque=bitrock.wear_flat_torque(wf, phys.a, phys.mu, phys.gamma),
        )

    def fill(self, par: np.ndarray) -> None:
        """Write the coefficients into the kernel's parameter vector ``par`` (NPAR)."""
        par[k.P_MASS] = self.mass
        par[k.P_INV_MASS] = 1.0 / self.mass
        par[k.P_KA] = self.axial_stiffness
        par[k.P_CA] = self.axial_damping
        par[k.P_INV_INERTIA] = 1.0 / self.bit_inertia
        par[k.P_KT] = self.torsional_stiffness
        par[k.P_CW] = self.twist_damping
        par[k.P_CB] = self.bit_damping
        par[k.P_TOP_MODE] = _TOP_CODES[self.top]
        par[k.P_INV_TOP_INERTIA] = 1.0 / self.top_inertia
        par[k.P_TOP_DAMP] = self.top_damping
        par[k.P_PSI] = self.cutting_force_per_depth
        par[k.P_CTQ] = self.cutting_torque_per_depth
        par[k.P_WF] = self.wear_flat_force
        par[k.P_TF] = self.wear_flat_torque
        par[k.P_CF] = self.face_friction_per_force
        par[k.P_CF_DMU] = self.face_dmu
        par[k.P_CF_WS] = self.face_speed
        par[k.P_CF_DELTA] = self.face_exponent
        par[k.P_CF_CV] = self.face_viscous
