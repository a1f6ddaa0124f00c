"""Property test of the run engine and its trip policy: ``rig run tob`` (in process, the
built-in simulated rig, accelerated) under random fault schedules, judged from the recorded
raw frames (``tests/engine_frames.py``), not from the engine's bookkeeping:

(a) no motor command with enable set and a non-zero target while an interlock condition
    holds (a sample over a limit, a required device silent) or within the hold-off after it;
(b) however the run ends, the last motor command is zero and disabled;
(c) the recording is finished and readable (``run_ended`` is its last event);
(d) the summary and the exit code match what the recording shows.

``ENGINE_PROPERTY_EXAMPLES`` sets the number of schedules (default 200: about 5 minutes on
the 2-core CI machine).
"""

from __future__ import annotations

import json
import os
import shutil
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from rig.commands.run import TobRunOptions, run_tob
from rig.run.engine import EXIT_CODES
from rig.run.results import read_results_json
from tests.engine_frames import last_command_is_zero_and_disabled, read_run, violations

EXAMPLES = int(os.environ.get("ENGINE_PROPERTY_EXAMPLES", "200"))
HOLD_OFF_S = 0.8
MAX_TRIPS = 2
RUN_S = 9.0  # about the simulated length of a clean run of TINY

TINY = {
    "plan": "tob",
    "description": "1 stack x 2 speeds, very short windows (property test)",
    "stacks": {"n_disks": [3]},
    "speeds_rpm": [40.0, 60.0],
    "order": "ascending",
    "repeats": 1,
    "ramp_rpm_per_s": 80.0,
    "settle": {
        "window_s": 0.3, "check_every_s": 0.1, "min_s": 0.2, "max_s": 1.5,
        "tob": {"tolerance_Nm": 1.0, "tolerance_fraction": 0.1, "slope_Nm_per_s": 5.0},
        "bottom_speed": {"tolerance_rpm": 0.5, "tolerance_fraction": 0.1,
                         "slope_rpm_per_s": 2.0},
    },
    "averaging": {"min_revolutions": 1, "min_s": 0.3, "max_s": 2.5},
    "wob_check": {"settle_s": 0.2, "average_s": 0.2, "tolerance_fraction": 0.05,
                  "absolute_tolerance_fraction": 0.25, "on_fail": "abort"},
    "interlocks": {"on_trip": "continue", "stale_timeout_s": 1.5, "stop_timeout_s": 3.0,
                   "stick_slip_speed_fraction": 0.1, "stick_slip_time_fraction": 0.02,
                   "hold_off_s": HOLD_OFF_S, "max_trips_per_stack": MAX_TRIPS},
}

DEVICES = ("motor", "dynamometer", "top_encoder", "bottom_encoder", "lvdt")
at = st.floats(0.3, RUN_S, allow_nan=False).map(lambda x: round(x, 3))


def _fault(name: str, duration: tuple[float, float], device: Any = st.sampled_from(DEVICES),
           **params: Any) -> st.SearchStrategy[dict[str, Any]]:
    return st.fixed_dictionaries({
        "name": st.just(name), "at_s": at,
        "duration_s": st.floats(*duration).map(lambda x: round(x, 3)),
        "device": device, **params,
    })


FAULTS = st.one_of(
    _fault("torque_spike", (0.005, 2.5), device=st.just("dynamometer"),
           amplitude_Nm=st.floats(60.0, 320.0).map(lambda x: round(x, 1))),
    _fault("torque_spike", (0.005, 2.5), device=st.just("dynamometer"),
           amplitude_Nm=st.floats(60.0, 320.0).map(lambda x: round(x, 1))),
    _fault("stuck_sensor", (0.1, 3.0)),
    _fault("silent_node", (0.05, 2.5)),
    _fault("bus_off", (0.1, 1.0), device=st.sampled_from((*DEVICES, None))),
    _fault("late_frames", (0.2, 3.0), delay_s=st.floats(0.005, 0.2)),
    _fault("dropped_frames", (0.2, 3.0), fraction=st.floats(0.05, 0.9)),
)
SCHEDULES = st.lists(FAULTS, min_size=0, max_size=4)


@pytest.fixture(scope="module")
def protocol(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Path]:
    path = tmp_path_factory.mktemp("engine_property") / "tiny.yaml"
    path.write_text(yaml.safe_dump(TINY, sort_keys=False))
    with pytest.MonkeyPatch.context() as mp:  # the plot is not under test (a third of the time)
        mp.setattr("rig.run.results.plot_tob_curves", lambda *a, **k: None)
        yield path


@settings(max_examples=EXAMPLES, deadline=None, derandomize=True, database=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
@given(schedule=SCHEDULES, seed=st.integers(0, 3))
def test_trip_policy_holds_under_random_faults(protocol: Path, tmp_path_factory: Any,
                                               schedule: list[dict[str, Any]],
                                               seed: int) -> None:
    out_dir = tmp_path_factory.mktemp("run")

    def inject(handle: Any, session: Any) -> None:
        for fault in schedule:
            session.sim.add_fault({k: v for k, v in fault.items() if v is not None})

    try:
        outcome = run_tob(TobRunOptions(protocol=str(protocol), out=str(out_dir), live=False,
                                        keyboard=False, quiet=True, seed=seed,
                                        before_run=inject,
                                        # the recorder in a thread: a writer process starts
                                        # in about 1 s, 200 times (tests/test_record_process.py)
                                        writer_process=False))
        why = json.dumps(schedule)
        if os.environ.get("ENGINE_PROPERTY_LOG"):
            print("\nSTATUS", outcome.status, outcome.summary.steps, outcome.reason[:90])
        run = read_run(outcome.recording)  # (c) readable
        # (a) never moving into a fault or within the hold-off after it
        bad = violations(run, HOLD_OFF_S)
        assert not bad, f"{why}: {bad[:3]}"
        # (b) however it ended
        assert last_command_is_zero_and_disabled(run), f"{why}: {run.commands[-1:]}"
        # (c) finished: the run_ended event is the last one, and agrees with the summary
        assert run.events and run.events[-1]["kind"] == "run_ended", why
        ended = run.events[-1]
        assert ended["status"] == outcome.status, why
        # (d) the summary and the exit code match what the recording shows
        assert outcome.exit_code == EXIT_CODES[outcome.status], why
        trips = [e for e in run.events if e["kind"] == "interlock_tripped"]
        step_trips = [e for e in trips if e.get("action") == "trip"]
        done = [e for e in run.events if e["kind"] == "step_done"]
        _, results = read_results_json(outcome.results_json)
        assert len(results) == len(done) == outcome.summary.steps, why
        assert sum(r.tripped for r in results) == sum(e["tripped"] for e in done), why
        if outcome.status in ("finished", "tripped"):
            assert len(results) == 2, why
            assert (outcome.status == "tripped") == bool(step_trips), why
            assert len(step_trips) <= MAX_TRIPS, why
        else:
            assert outcome.status == "aborted", why
        if len(step_trips) > MAX_TRIPS:
            assert outcome.status == "aborted", why
        if not schedule:
            assert outcome.status == "finished" and not trips, (outcome.reason, why)
    finally:
        shutil.rmtree(out_dir, ignore_errors=True)
