"""The simulated rig: a node that owns a rig plant and speaks ``config/aberdeen.dbc`` on a bus.

Imports nothing of ``rig`` or ``drivers`` and reads no file: the configuration arrives as
validated mappings; the frame codec is its own, built from the DBC.

    import can
    from sim.rig import SimulatedRig

    # db: the cantools database; rig_raw, plant_raw: the rig.yaml and sim.yaml mappings as
    # validated by the application (rig.config.rig.load_rig_config().raw,
    # rig.config.sim.load_plant_config())
    bus = can.Bus(interface="virtual", channel="demo", ignore_config=True,
                  preserve_timestamps=True)
    with SimulatedRig(bus, db, rig_raw, plant_raw, seed=1, faults=["torque_spike@5"]) as sim:
        sim.set_disk_stack(4)       # operator action on the plant, not a frame
        sim.advance(0.005)          # accelerated: apply MOTOR_CMDs, step, send the frames
        sim.run_realtime(2.0)       # or pace to the wall clock (report: p99 lateness)

Modules: :mod:`~sim.rig.config` (plant parameters and the rig calibration),
:mod:`~sim.rig.codec` (DBC layouts), :mod:`~sim.rig.kernel` (compiled plant, sensors and
packing), :mod:`~sim.rig.faults` (fault injection), :mod:`~sim.rig.frames` (cheap
``can.Message`` construction), :mod:`~sim.rig.node` (the node itself).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from sim.rig.config import PlantParams, RigCalibration
from sim.rig.faults import FAULT_NAMES, Fault, faults_from_config, parse_fault_spec

if TYPE_CHECKING:
    from sim.rig.node import PlantState, RealtimeReport, SimulatedRig

_NODE_NAMES = ("PlantState", "RealtimeReport", "SimulatedRig")


def __getattr__(name: str) -> Any:
    """The node's names, imported on first use: the node compiles (numba) and imports
    python-can, which a reader of the fault or plant configuration (``rig simulate``'s
    config loading) does not need."""
    if name in _NODE_NAMES:
        from sim.rig import node

        return getattr(node, name)
    raise AttributeError(f"module 'sim.rig' has no attribute {name!r}")

__all__ = [
    "FAULT_NAMES",
    "Fault",
    "PlantParams",
    "PlantState",
    "RealtimeReport",
    "RigCalibration",
    "SimulatedRig",
    "faults_from_config",
    "parse_fault_spec",
]
