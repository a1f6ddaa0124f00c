"""Interlocks, operators and keyboard controls of the TOB runner (no rig needed), and a pause
from the controls on the simulated rig."""

from __future__ import annotations

import io
import json
import math
import os
import threading
import time
from pathlib import Path
from typing import Any

import pytest

from rig.config.plan import StackSpec
from rig.config.rig import load_rig_config
from rig.run.interlocks import ForceTorqueLimits, MotorFault, SpindleTravel, StaleDevices
from rig.run.operator import AutomaticOperator, KeyboardControl, TerminalOperator, describe_stack

LIMITS = load_rig_config().limits
STACK = StackSpec(index=3, n_disks=3, wob_nominal_N=1352.5)


def test_force_torque_limits() -> None:
    lim = ForceTorqueLimits(LIMITS)
    assert lim.check_dynamometer(1.0, 2000.0, 149.9, 10.0, -10.0) is None
    assert lim.check_dynamometer(1.0, 2000.0, 10.0, math.nan, math.nan) is None  # no Fx/Fy yet
    trip = lim.check_dynamometer(1.5, 2000.0, 150.1)
    assert trip is not None and trip.signal == "tob_Nm" and trip.t_s == 1.5
    assert trip.kind == "limit" and trip.action == "step" and trip.limit == 150.0
    assert lim.check_dynamometer(1.0, 2000.0, -151.0).signal == "tob_Nm"
    assert lim.check_dynamometer(1.0, 20001.0, 1.0).signal == "wob_N"
    assert lim.check_dynamometer(1.0, -5001.0, 1.0).signal == "wob_N"
    assert lim.check_dynamometer(1.0, 100.0, 1.0, 0.0, 5001.0).signal == "fy_N"
    assert lim.check_motor_torque(1.0, 100.0) is None
    assert lim.check_motor_torque(1.0, -151.0).signal == "motor_torque_Nm"
    assert json.dumps(lim.check_dynamometer(1.0, 1.0, 200.0).to_event())


def test_spindle_travel_margin() -> None:
    sp = SpindleTravel(LIMITS)  # 0-220 mm, 5 mm margin
    assert sp.check(0.0, 0.030) is None
    assert sp.check(0.0, 0.2149) is None
    trip = sp.check(2.0, 0.2151)
    assert trip is not None and trip.kind == "spindle" and trip.limit == pytest.approx(0.215)
    assert sp.check(2.0, 0.004).limit == pytest.approx(0.005)


def test_stale_devices_and_motor_fault() -> None:
    st = StaleDevices(["motor", "dynamometer"], timeout_s=3.0)
    assert st.stale({"motor": False, "dynamometer": False, "lvdt": True}) == []
    assert st.stale({"motor": False, "dynamometer": True}) == ["dynamometer"]
    trip = st.trip(5.0, ["dynamometer"])
    assert trip.action == "pause" and "dynamometer" in trip.message
    assert MotorFault().check(1.0, 0) is None
    assert MotorFault().check(1.0, 3).action == "abort"


class FakeSimulatedRig:
    def __init__(self) -> None:
        self.stacks: list[int] = []

    def set_disk_stack(self, n: int) -> None:
        self.stacks.append(n)


def test_automatic_operator() -> None:
    sim = FakeSimulatedRig()
    op = AutomaticOperator(sim)
    op.change_stack(STACK)
    assert sim.stacks == [3]
    assert op.wob_check_failed(STACK, 1000.0) == "abort"
    assert AutomaticOperator(sim, on_wob_fail="warn").wob_check_failed(STACK, 1.0) == "accept"
    assert op.reset_spindle() is False  # a plant without a spindle reset


def test_terminal_operator_prompts_with_stack_and_kN() -> None:
    out = io.StringIO()
    answers = iter(["", "r", "a", "x"])
    op = TerminalOperator(out=out, read_line=lambda prompt: next(answers))
    op.change_stack(STACK)
    assert "3 disk(s)" in out.getvalue() and "1.353 kN" in out.getvalue()
    assert op.wob_check_failed(STACK, 1200.0) == "retry"
    assert op.wob_check_failed(STACK, 1200.0) == "accept"
    assert op.wob_check_failed(STACK, 1200.0) == "abort"
    assert "1.200 kN" in out.getvalue()
    assert describe_stack(STACK).startswith("stack 4:")


def test_keyboard_control_off_without_a_tty() -> None:
    kb = KeyboardControl(io.StringIO()).start()
    assert kb.active is False
    kb.close()


def test_keyboard_control_reads_keys_from_a_terminal() -> None:
    master, slave = os.openpty()
    stream = os.fdopen(slave, "r")
    try:
        kb = KeyboardControl(stream).start()
        assert kb.active
        os.write(master, b"p")
        assert _wait_for(kb.pause_requested.is_set)
        os.write(master, b"r")
        assert _wait_for(lambda: not kb.pause_requested.is_set())
        os.write(master, b"q")
        assert _wait_for(kb.stop_requested.is_set)
        kb.close()
        kb.close()  # idempotent
    finally:
        stream.close()
        os.close(master)


def _wait_for(cond: Any, timeout: float = 2.0) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if cond():
            return True
        time.sleep(0.01)
    return False


class FakeControls:
    """Stands in for the keyboard: pause requested from the start."""

    def __init__(self) -> None:
        self.pause_requested = threading.Event()
        self.stop_requested = threading.Event()
        self.pause_requested.set()


def test_pause_at_a_checkpoint_holds_the_motor_at_zero(tmp_path: Path) -> None:
    from rig.commands.run import TobRunOptions, run_tob
    from tests.test_runner_faults import _decoded, _events, _protocol, assert_motor_ended_at_zero

    controls = FakeControls()

    def resume_later(handle: Any, session: Any) -> None:
        def tick(now: float) -> None:
            if now >= 2.0:
                controls.pause_requested.clear()

        session.on_tick(tick)

    out = run_tob(TobRunOptions(
        protocol=str(_protocol(tmp_path, stacks={"n_disks": [2]})), out=str(tmp_path / "r"),
        live=False, quiet=True, controls=controls, before_run=resume_later,
    ))
    assert out.status == "finished" and out.summary.steps == 2
    events = _events(out.recording)
    kinds = [e["kind"] for e in events]
    paused = events[kinds.index("paused")]
    resumed = events[kinds.index("resumed")]
    assert paused["reason"] == "operator" and resumed["t_s"] >= 2.0
    speeds = [d["Motor_ActualSpeed"] for t, d in _decoded(out.recording, 0x081)
              if paused["t_s"] <= t <= resumed["t_s"]]
    assert speeds and max(abs(s) for s in speeds) < 0.5
    assert_motor_ended_at_zero(out.recording)


def _dyn_frames(db: Any, t_s: float, counter: int, mz_Nm: float) -> list[Any]:
    """The dynamometer's frame pair for one sample (DBC-encoded, cantools), at ``t_s``."""
    import can

    cal = load_rig_config().raw["calibration"]["dynamometer"]
    fxy = db.get_message_by_name("DYN_FXY").encode(
        {"Dyn_FxCharge": 0.0, "Dyn_FyCharge": 0.0, "Dyn_FxySat": 0, "Dyn_Fxy_Status": 0,
         "Dyn_Fxy_Counter": counter})
    fzmz = db.get_message_by_name("DYN_FZMZ").encode(
        {"Dyn_FzCharge": 1000.0 * cal["fz_pC_per_N"], "Dyn_MzCharge": mz_Nm * cal["mz_pC_per_Nm"],
         "Dyn_FzMzSat": 0, "Dyn_FzMz_Status": 0, "Dyn_FzMz_Counter": counter})
    return [can.Message(timestamp=t_s, arbitration_id=0x100, data=fxy, is_extended_id=False),
            can.Message(timestamp=t_s, arbitration_id=0x101, data=fzmz, is_extended_id=False)]


def test_a_limit_holds_on_its_latest_sample_or_while_the_device_is_stale() -> None:
    """A device whose samples come slower than the engine looks (or in bursts, as in a busy
    guest) is not "unknown" between two samples: the TOB run over vcan0 in the QEMU guest
    never cleared its pause because each look without a new sample counted as holding."""
    from drivers import DriverSet
    from rig.run.suspenders import ForceTorqueSuspender

    config = load_rig_config()
    db = config.load_dbc()
    drivers = DriverSet.from_config(None, db, config.raw)
    dyn = drivers["dynamometer"]
    fired: list[Any] = []
    suspender = ForceTorqueSuspender(LIMITS)
    suspender.attach({"dynamometer": dyn}, fired.append)
    assert suspender.holds(0.0)  # nothing heard yet: unknown
    t = 10.0
    for counter, mz in enumerate([20.0, 21.0]):
        for msg in _dyn_frames(db, t + counter * 1e-3, counter, mz):
            drivers.on_message_received(msg)
    assert not fired
    # looks in quick succession without a new sample in between: clear each time
    assert [suspender.holds(t + 0.001 + k * 1e-3) for k in range(5)] == [False] * 5
    # silent past the driver's own staleness bound: holds again
    assert suspender.holds(t + 0.001 + 2 * dyn.stale_timeout_s)
    # a sample over the limit holds until a sample under it comes
    t2 = t + 1.0
    for msg in _dyn_frames(db, t2, 2, 160.0):
        drivers.on_message_received(msg)
    assert fired and fired[-1].signal == "tob_Nm"
    assert suspender.holds(t2 + 1e-4) and suspender.holds(t2 + 2e-4)
    for counter, mz in ((3, 30.0), (4, 170.0), (5, 30.0)):
        for msg in _dyn_frames(db, t2 + (counter - 2) * 1e-3, counter, mz):
            drivers.on_message_received(msg)
        if counter == 3:
            assert not suspender.holds(t2 + 1.1e-3)  # the latest sample is under the limit
    assert suspender.holds(t2 + 3.1e-3)  # one was over it since the last look
    assert not suspender.holds(t2 + 3.2e-3)


@pytest.mark.parametrize("which", ["force_torque", "motor_torque", "spindle"])
def test_the_batch_precheck_never_hides_a_trip(which: str) -> None:
    """A sample-limit suspender skips the per-sample checks of a batch when its extremes are
    within every limit: 20,000 random batches (values around the limits, exactly at them,
    NaN anywhere, as the unpaired Fx/Fy are), with the extremes computed from the columns
    and as the compiled decoder hands them over; every batch one of the per-sample checks
    trips on must go to those checks."""
    import dataclasses
    import random

    import numpy as np

    from drivers import SampleBatch
    from rig.run.suspenders import ForceTorqueSuspender, MotorTorqueSuspender, SpindleSuspender

    rng = random.Random(17)
    lim = ForceTorqueLimits(LIMITS)
    travel = SpindleTravel(LIMITS)
    if which == "force_torque":
        suspender: Any = ForceTorqueSuspender(LIMITS)
        bounds = {"mz_Nm": (-lim.tob_limit_Nm, lim.tob_limit_Nm),
                  "fz_N": (lim.wob_min_N, lim.wob_max_N),
                  "fx_N": (-lim.lateral_N, lim.lateral_N),
                  "fy_N": (-lim.lateral_N, lim.lateral_N)}
    elif which == "motor_torque":
        suspender = MotorTorqueSuspender(LIMITS)
        bounds = {"torque_Nm": (-lim.motor_torque_Nm, lim.motor_torque_Nm)}
    else:
        suspender = SpindleSuspender(LIMITS)
        bounds = {"position_m": (travel.low_m, travel.high_m)}
    names = ["t_s", *bounds]
    Sample = dataclasses.make_dataclass("Sample", [(n, float) for n in names])

    def value(low: float, high: float) -> float:
        pick = rng.random()
        if pick < 0.05:
            return math.nan
        if pick < 0.10:
            return rng.choice([low, high, math.nextafter(low, -math.inf),
                               math.nextafter(high, math.inf)])
        if pick < 0.97:
            return rng.uniform(low, high)
        return rng.uniform(high, 1.5 * high + 1.0) if rng.random() < 0.5 else rng.uniform(
            low - 0.5 * abs(low) - 1.0, low)

    tripping = skipped = 0
    for _ in range(20_000):
        n = rng.randint(1, 12)
        cols = {"t_s": [0.001 * i for i in range(n)]}
        cols.update({name: [value(*b) for _ in range(n)] for name, b in bounds.items()})
        floats = np.array([cols[name] for name in names])
        with np.errstate(invalid="ignore"):
            ext = np.array([floats.min(axis=1), floats.max(axis=1)])  # NaN propagates
        batches = [SampleBatch(Sample, {k: np.array(v) for k, v in cols.items()}),
                   SampleBatch.from_rows(Sample, floats, np.zeros((0, n), dtype=np.int64),
                                         {name: ("f", i) for i, name in enumerate(names)}, ext)]
        trips = [suspender.check_values(*(cols[f][i] for f in suspender.fields))
                 for i in range(n)]
        may = [suspender._may_trip(batch) for batch in batches]
        if any(t is not None for t in trips):
            tripping += 1
            assert all(may), cols
        elif not any(may):
            skipped += 1
    assert tripping > 2000 and skipped > 2000  # both kinds of batch were tried
