"""Record the simulated rig drilling at constant speeds with a chosen bit (for the
regenerative study and the analysis tests): no TOB plan, just steps marked by run events.

Each step: set the speed, wait ``settle_s``, ``step_settled`` event, wait ``window_s``,
``step_done`` event; ``rig.analysis`` then takes its windows from those events. The plant is
``config/sim.yaml`` with ``bit.blade_spacing_deg`` replaced; the recording carries it as the
``sim.yaml`` attachment and in the ``rig`` metadata (``blade_spacing_deg``).
"""

from __future__ import annotations

import copy
import time
from collections.abc import Sequence
from pathlib import Path


def record_constant_speed_steps(path: str | Path, blade_spacing_deg: Sequence[float],
                                stacks: Sequence[int], speeds_rpm: Sequence[float],
                                settle_s: float, window_s: float, seed: int = 0,
                                label: str = "") -> float:
    """Drive the simulated rig (accelerated) through ``stacks`` x ``speeds_rpm`` and record
    the session to ``path``. Returns the wall time (s). The motor ends at zero."""

    from rig.config.sim import load_plant_config, validate_plant_config
    from rig.recording.writer import record_session
    from rig.session.core import Session

    plant = copy.deepcopy(load_plant_config())
    plant["bit"]["blade_spacing_deg"] = [float(a) for a in blade_spacing_deg]
    plant = validate_plant_config(plant, plant["_file"])
    start = time.perf_counter()
    session = Session("sim", plant_config=plant, seed=seed)
    recorder = None
    try:
        recorder = record_session(session, path, notes="constant-speed steps", bit=label,
                                  plant=plant)
        motor = session.motor
        motor.set_acceleration_rpm_per_s(60.0)
        try:
            for stack_index, n_disks in enumerate(stacks):
                motor.stop_rotation()
                session.sleep(3.0)
                session.set_disk_stack(n_disks)
                session.sleep(2.0)
                motor.enable()
                for rpm in speeds_rpm:
                    motor.set_speed_rpm(rpm)
                    session.sleep(settle_s)
                    info = {"speed_cmd_rpm": rpm, "n_disks": n_disks,
                            "stack_index": stack_index}
                    recorder.event("step_settled", t_s=session.now(), **info)
                    session.sleep(window_s)
                    recorder.event("step_done", t_s=session.now(), **info)
        finally:
            motor.stop_rotation()
            session.sleep(3.0)
            motor.disable()
            session.sleep(0.5)
    finally:
        session.close()
        if recorder is not None:
            recorder.close()
    return time.perf_counter() - start
