"""A short TOB protocol (2 stacks x 3 speeds, short windows) end to end over socketcan:vcan0,
in real time (on the rig clock), recorded: ``rig run tob --bus socketcan:vcan0`` with the
simulated rig in another process changing its own disks (the automatic operator).

The reference is the closed-form steady torque of the simulated plant (``PlantParams.
steady_tob_Nm`` of config/sim.yaml) at the measured WOB and bit speed: the real-time run over
vcan0 must land on it. (An accelerated reference run would cost a minute in the guest.)
"""

from __future__ import annotations

import json
import math
import shutil
import tempfile
from pathlib import Path
from typing import Any

import pytest
import yaml

from tests.socketcan_support import (
    BUS_SPEC,
    IN_GUEST,
    SimulatedRigProcess,
    VcanRig,
    quiet_vcan0,  # noqa: F401  (fixture)
    socketcan_ci_guard,  # noqa: F401  (autouse: a skip fails under CI=true)
)

pytestmark = pytest.mark.socketcan

#: The run's rig clock in the guest (the run is ~14 s of rig time: ~95 s of wall time at 0.15;
#: at 0.2 the guest's recorder and drivers fell behind the bus now and then).
TOB_TIME_SCALE = float(__import__("os").environ.get("VCAN_TOB_TIME_SCALE",
                                                    "0.15" if IN_GUEST else "1"))

SPEEDS_RPM = [90.0, 110.0, 130.0]
RPM_PER_RAD_S = 60.0 / (2.0 * math.pi)
PROTOCOL = {
    "plan": "tob",
    "description": "socketcan test: 2 stacks x 3 speeds, short windows",
    "stacks": {"n_disks": [2, 6]},
    "speeds_rpm": SPEEDS_RPM,
    "order": "ascending",
    "repeats": 1,
    "ramp_rpm_per_s": 120.0,
    "settle": {"window_s": 0.2, "check_every_s": 0.1, "min_s": 0.2, "max_s": 2.0,
               "tob": {"tolerance_Nm": 1.0, "tolerance_fraction": 0.1, "slope_Nm_per_s": 5.0},
               "bottom_speed": {"tolerance_rpm": 1.0, "tolerance_fraction": 0.1,
                                "slope_rpm_per_s": 5.0}},
    "averaging": {"min_revolutions": 1, "min_s": 0.2, "max_s": 3.0},
    "wob_check": {"settle_s": 0.2, "average_s": 0.2, "tolerance_fraction": 0.1,
                  "absolute_tolerance_fraction": 0.25, "on_fail": "warn"},
    "interlocks": {"on_trip": "continue", "stale_timeout_s": 5.0, "stop_timeout_s": 10.0,
                   "stick_slip_speed_fraction": 0.1, "stick_slip_time_fraction": 0.02},
}


def _run(protocol: Path, out: Path, bus: str) -> Any:
    from rig.commands.run import TobRunOptions, run_tob

    return run_tob(TobRunOptions(protocol=str(protocol), bus=bus, out=str(out), live=False,
                                 quiet=True, keyboard=False, seed=4))


@pytest.fixture
def tob_sim(quiet_vcan0: None) -> Any:  # noqa: F811
    """A simulated rig of its own (fresh plant, no disks yet), the shared one paused."""
    with SimulatedRigProcess("--seed", "4", time_scale=TOB_TIME_SCALE) as sim:
        yield sim


@pytest.mark.xfail(IN_GUEST, strict=False,
                   reason="the TCG guest on a busy host stalls its receiving Python for seconds "
                   "(every device stale at once), longer than the run's resume timeout; the "
                   "engine's flicker on slow devices that also aborted it is fixed (issue 12)")
def test_short_tob_protocol_over_vcan0_in_real_time(tob_sim: Any, tmp_path: Path,
                                                     monkeypatch: pytest.MonkeyPatch,
                                                     request: pytest.FixtureRequest) -> None:
    import rig.commands.run as run_command
    from rig.recording.reader import open_recording

    protocol = tmp_path / "tob-vcan.yaml"
    protocol.write_text(yaml.safe_dump(PROTOCOL, sort_keys=False))
    opened: list[VcanRig] = []

    def open_vcan_session(bus_spec: str, rig_config: Any, options: Any) -> VcanRig:
        assert bus_spec == BUS_SPEC
        rig = VcanRig(tob_sim, rig_config)
        opened.append(rig)
        return rig

    monkeypatch.setattr(run_command, "_open_session", open_vcan_session)
    out = tmp_path / "vcan"
    shm = Path("/dev/shm")
    if IN_GUEST and shm.is_dir():  # tmp_path is on 9p there: slow writes would hold the recorder
        out = Path(tempfile.mkdtemp(prefix="tob-vcan-", dir=shm))
        request.addfinalizer(lambda: shutil.rmtree(out, ignore_errors=True))
    outcome = _run(protocol, out, BUS_SPEC)
    assert outcome.status == "finished", outcome.reason
    results = json.loads(outcome.results_json.read_text())
    steps = results["steps"] if isinstance(results, dict) and "steps" in results else results
    assert len(outcome.summary.results) == 6
    by_stack: dict[int, list[Any]] = {}
    for r in outcome.summary.results:
        by_stack.setdefault(r.n_disks, []).append(r)
        assert not r.tripped
        assert r.speed_cmd_rpm in SPEEDS_RPM
        assert r.bottom_speed_mean_rpm == pytest.approx(r.speed_cmd_rpm, rel=0.1)
        assert math.isfinite(r.tob_mean_Nm) and r.tob_mean_Nm > 0
        assert r.window_end_s > r.window_start_s
    assert sorted(by_stack) == [2, 6]
    # more weight on bit, more torque on bit (every speed)
    for light, heavy in zip(by_stack[2], by_stack[6]):
        assert heavy.wob_mean_N > light.wob_mean_N + 400.0
        assert heavy.tob_mean_Nm > light.tob_mean_Nm
    assert steps

    # the recording: raw frames from vcan0, the six step results, the run's events
    with open_recording(outcome.recording) as rec:
        frames = list(rec.frames())
        events = [m for _, m in rec.messages("/events")]
        recorded_steps = [m for _, m in rec.messages("/results/steps")]
        metadata = rec.metadata()
    kinds = [e["kind"] for e in events]
    assert kinds[0] == "run_started" and kinds[-1] == "run_ended"
    assert kinds.count("stack_changed") == 2 and kinds.count("step_done") == 6
    assert len(recorded_steps) == 6
    assert metadata["rig"]["bus"] == BUS_SPEC
    ids = {m.arbitration_id for m in frames}
    assert {0x080, 0x081, 0x100, 0x101, 0x110, 0x111, 0x120, 0x130, 0x140} <= ids
    # whatever ends a plan, the motor ends at zero: the last command sent is a zero target
    from rig.config.rig import load_rig_config

    db = load_rig_config().load_dbc()
    last_cmd = [m for m in frames if m.arbitration_id == 0x080][-1]
    assert db.decode_message(0x080, last_cmd.data, decode_choices=False)[
        "MotorCmd_TargetSpeed"] == 0.0
    assert opened and opened[0].motor.latest.speed_rpm == pytest.approx(0.0, abs=2.0)

    # the steady torque of the simulated plant's characteristic at the measured WOB and speed
    from rig.config.sim import load_plant_config
    from sim.rig.config import PlantParams

    plant = PlantParams.from_config(load_plant_config())
    for r in outcome.summary.results:
        expected = plant.steady_tob_Nm(r.wob_mean_N, r.bottom_speed_mean_rpm / RPM_PER_RAD_S)
        assert r.tob_mean_Nm == pytest.approx(expected, rel=0.1, abs=1.0), (r.n_disks,
                                                                            r.speed_cmd_rpm)
