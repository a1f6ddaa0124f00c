"""The simulated rig: a node that owns a rig plant and speaks ``config/aberdeen.dbc`` on a bus.

Imports nothing of ``rig`` or ``drivers``; the frame codec is its own, built from the DBC.
"""

from __future__ import annotations

from sim.rig.config import PlantParams, RigCalibration, load_plant_config
from sim.rig.faults import FAULT_NAMES, Fault, faults_from_config, load_faults, parse_fault_spec
from sim.rig.node import PlantState, RealtimeReport, SimulatedRig

__all__ = [
    "FAULT_NAMES",
    "Fault",
    "PlantParams",
    "PlantState",
    "RealtimeReport",
    "RigCalibration",
    "SimulatedRig",
    "faults_from_config",
    "load_faults",
    "load_plant_config",
    "parse_fault_spec",
]
