"""Helpers of the recording and replay tests: record a short session of the simulated rig."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import can


@dataclass
class RecordedSession:
    """A recording made by the tests, with what an independent listener saw beside it."""

    path: Path
    frames: list[can.Message]
    samples: dict[str, int]
    stats: Any
    events: list[dict[str, Any]] = field(default_factory=list)
    steps: list[dict[str, Any]] = field(default_factory=list)


class FrameCollector(can.Listener):
    """Keeps every frame it is given (the reference the recording is compared with)."""

    def __init__(self) -> None:
        self.frames: list[can.Message] = []

    def on_message_received(self, msg: can.Message) -> None:
        self.frames.append(msg)

    def on_error(self, exc: Exception) -> None:  # pragma: no cover - never expected
        raise AssertionError(f"listener error: {exc!r}")


def require_simulated_rig() -> None:
    """Skip the test where the simulated rig (``sim.rig.SimulatedRig``) is not built yet."""
    import pytest

    import sim.rig

    if not hasattr(sim.rig, "SimulatedRig"):
        pytest.skip("sim.rig.SimulatedRig is not available")


def record_sim(
    path: Path, duration_s: float = 3.0, speeds_rpm: tuple[float, ...] = (20.0, 40.0), seed: int = 1
) -> RecordedSession:
    """Record the simulated rig stepping through ``speeds_rpm``, with events and step results."""
    from rig.recording.writer import record_session
    from rig.session.core import Session

    require_simulated_rig()
    collector = FrameCollector()
    samples: dict[str, int] = {}
    events: list[dict[str, Any]] = []
    steps: list[dict[str, Any]] = []
    with Session("sim", seed=seed) as session:
        recorder = record_session(
            session, path, notes="test recording", bit="test bit", rock="test rock"
        )
        session.add_listener(collector)
        for device, driver in session.drivers.drivers.items():
            samples[device] = 0

            def count(_sample: Any, device: str = device) -> None:
                samples[device] += 1

            driver.subscribe(count)
        recorder.event("run_started", session.now(), protocol="test")
        events.append({"kind": "run_started"})
        session.motor.enable()
        per_step = duration_s / len(speeds_rpm)
        for index, rpm in enumerate(speeds_rpm):
            t0 = session.now()
            session.motor.set_speed_rpm(rpm)
            recorder.event("step_started", session.now(), speed_cmd_rpm=rpm)
            session.sleep(per_step)
            bottom = session.drivers.bottom_encoder.latest
            dyn = session.drivers.dynamometer.latest
            result = {
                "session": path.stem,
                "stack_index": 0,
                "n_disks": 0,
                "wob_nominal_N": 850.0,
                "wob_mean_N": dyn.fz_N if dyn else math.nan,
                "speed_cmd_rpm": rpm,
                "bottom_speed_mean_rpm": bottom.speed_rad_s * 60 / (2 * math.pi)
                if bottom
                else math.nan,
                "tob_mean_Nm": dyn.mz_Nm if dyn else math.nan,
                "settled": True,
                "window_start_s": t0,
                "window_end_s": session.now(),
                "tripped": False,
                "stick_slip": False,
            }
            recorder.step_result(result)
            recorder.event("step_done", session.now(), step=index)
            recorder.flush()
            steps.append(result)
            events += [{"kind": "step_started"}, {"kind": "step_done"}]
        session.motor.stop_rotation()
        recorder.event("run_ended", session.now(), reason="done")
        events.append({"kind": "run_ended"})
    return RecordedSession(path, collector.frames, samples, recorder.stats, events, steps)
