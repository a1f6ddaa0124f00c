"""The TOB protocol files, their validation and the plan, stepped by hand (no hardware)."""

from __future__ import annotations

import copy
import math
from pathlib import Path

import numpy as np
import pytest
import yaml

from rig.config.plan import (
    DEFAULT_PROTOCOL,
    QUICK_PROTOCOL,
    load_tob_plan_config,
    parse_tob_plan_config,
    rig_context,
)
from rig.errors import ConfigError
from rig.plans.messages import (
    Average,
    ChangeStack,
    Checkpoint,
    CheckWob,
    FinishStep,
    SetSpeed,
    StartStep,
    StopMotor,
    WaitSettled,
)
from rig.plans.tob import estimate_plan_s, plan_steps, tob_plan

RIG_YAML = Path(__file__).resolve().parents[1] / "config" / "rig.yaml"


@pytest.fixture(scope="module")
def raw_default() -> dict:
    return yaml.safe_load(DEFAULT_PROTOCOL.read_text())


def _context():
    return rig_context(yaml.safe_load(RIG_YAML.read_text()))


def test_default_protocol_is_the_seed_experiment() -> None:
    wob, limits = _context()
    cfg = load_tob_plan_config(DEFAULT_PROTOCOL, wob=wob, limits=limits)
    kn = [s.wob_nominal_kN for s in cfg.stacks]
    assert len(kn) == 9 and kn[0] == pytest.approx(0.85) and kn[-1] == pytest.approx(2.19)
    assert len(cfg.speeds_rpm) == 11
    assert min(cfg.speeds_rpm) == 0.5 and max(cfg.speeds_rpm) == 54.0
    # denser at low speed: the gaps grow with speed
    gaps = np.diff(sorted(cfg.speeds_rpm))
    assert gaps[:5].mean() < gaps[5:].mean()
    assert len(plan_steps(cfg)) == 99


def test_quick_protocol_has_all_stacks_and_five_speeds() -> None:
    cfg = load_tob_plan_config(QUICK_PROTOCOL)
    assert len(cfg.stacks) == 9 and len(cfg.speeds_rpm) == 5


def test_stacks_by_nominal_kN_map_to_disk_counts(raw_default: dict) -> None:
    raw = copy.deepcopy(raw_default)
    raw["stacks"] = {"wob_kN": [0.85, 1.185, 2.19]}
    cfg = parse_tob_plan_config(raw)
    assert [s.n_disks for s in cfg.stacks] == [0, 2, 8]
    raw["stacks"] = {"wob_kN": [5.0]}
    with pytest.raises(ConfigError, match=r"stacks\.wob_kN\[0\]"):
        parse_tob_plan_config(raw)


@pytest.mark.parametrize(
    "edit, key",
    [
        (lambda r: r.pop("speeds_rpm"), "speeds_rpm"),
        (lambda r: r.__setitem__("speeds_rpm", [1.0, "fast"]), r"speeds_rpm\[1\]"),
        (lambda r: r.__setitem__("speeds_rpm", [0.1, 5.0]), r"speeds_rpm\[0\]"),
        (lambda r: r.__setitem__("speeds_rpm", [5.0, 5.0]), "speeds_rpm"),
        (lambda r: r.__setitem__("order", "random"), "order"),
        (lambda r: r.__setitem__("ramp_rpm_per_s", 0), "ramp_rpm_per_s"),
        (lambda r: r.__setitem__("ramp_rpm_per_s", 500.0), "ramp_rpm_per_s"),
        (lambda r: r.__setitem__("repeats", 0), "repeats"),
        (lambda r: r.__setitem__("speed_rpm", [1.0]), "speed_rpm"),  # typo: unknown key
        (lambda r: r["stacks"].__setitem__("n_disks", [0, 12]), r"stacks\.n_disks\[1\]"),
        (lambda r: r["stacks"].__setitem__("wob_kN", [1.0]), "stacks"),
        (lambda r: r["settle"].__setitem__("max_s", 1.0), r"settle\.max_s"),
        (lambda r: r["settle"]["tob"].pop("slope_Nm_per_s"), r"settle\.tob\.slope_Nm_per_s"),
        (lambda r: r["averaging"].__setitem__("min_revolutions", 0.5), "min_revolutions"),
        (lambda r: r["wob_check"].__setitem__("on_fail", "ignore"), r"wob_check\.on_fail"),
        (lambda r: r["interlocks"].__setitem__("on_trip", "pray"), r"interlocks\.on_trip"),
        (lambda r: r["interlocks"].__setitem__("stale_timeout_s", math.nan), "stale_timeout_s"),
    ],
)
def test_invalid_protocol_names_the_key(raw_default: dict, edit, key: str) -> None:
    raw = copy.deepcopy(raw_default)
    edit(raw)
    with pytest.raises(ConfigError, match=key) as info:
        parse_tob_plan_config(raw, "bad.yaml")
    assert str(info.value).startswith("bad.yaml: ")
    assert "expected" in str(info.value)


def test_unreadable_and_non_yaml_files(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="missing.yaml"):
        load_tob_plan_config(tmp_path / "missing.yaml")
    bad = tmp_path / "bad.yaml"
    bad.write_text("stacks: [unclosed\n")
    with pytest.raises(ConfigError, match=r"bad.yaml:2: \(syntax\): expected valid YAML"):
        load_tob_plan_config(bad)
    bad.write_text("- a list\n")
    with pytest.raises(ConfigError, match="a mapping"):
        load_tob_plan_config(bad)


def _kinds(msgs) -> list[str]:
    return [type(m).__name__ for m in msgs]


def test_plan_message_sequence_by_stepping_the_generator() -> None:
    cfg = load_tob_plan_config(QUICK_PROTOCOL)
    msgs = list(tob_plan(cfg))
    # per stack: stop, change, check, checkpoint; per step: 6 messages; final stop
    assert len(msgs) == 9 * 4 + 45 * 6 + 1
    assert _kinds(msgs[:4]) == ["StopMotor", "ChangeStack", "CheckWob", "Checkpoint"]
    assert _kinds(msgs[4:10]) == [
        "StartStep", "SetSpeed", "WaitSettled", "Average", "FinishStep", "Checkpoint",
    ]
    assert isinstance(msgs[-1], StopMotor)
    # the motor is stopped right before every disk change
    for i, m in enumerate(msgs):
        if isinstance(m, ChangeStack):
            assert isinstance(msgs[i - 1], StopMotor)
            assert isinstance(msgs[i + 1], CheckWob) and msgs[i + 1].stack == m.stack
    # speeds ascend within a stack, the commanded speed is the step's
    sets = [m for m in msgs if isinstance(m, SetSpeed)]
    assert [s.speed_rpm for s in sets[:5]] == sorted(cfg.speeds_rpm)
    assert all(s.speed_rpm == s.step.speed_cmd_rpm for s in sets)
    # a checkpoint after every step and every stack
    cps = [m for m in msgs if isinstance(m, Checkpoint)]
    assert sum(c.label == "step" for c in cps) == 45 and sum(c.label == "stack" for c in cps) == 9
    ids = [m.step.step_id for m in msgs if isinstance(m, FinishStep)]
    assert len(set(ids)) == 45


def test_order_both_and_repeats(raw_default: dict) -> None:
    raw = copy.deepcopy(raw_default)
    raw.update(order="both", repeats=2, speeds_rpm=[5.0, 1.0, 10.0])
    raw["stacks"] = {"n_disks": [0, 3]}
    cfg = parse_tob_plan_config(raw)
    steps = plan_steps(cfg)
    first = [(s.repeat, s.direction, s.speed_cmd_rpm) for s in steps if s.stack.index == 0]
    assert first == [
        (0, "up", 1.0), (0, "up", 5.0), (0, "up", 10.0), (0, "down", 5.0), (0, "down", 1.0),
        (1, "up", 1.0), (1, "up", 5.0), (1, "up", 10.0), (1, "down", 5.0), (1, "down", 1.0),
    ]
    assert [s.step_index for s in steps] == list(range(20))
    raw["order"] = "descending"
    assert [s.speed_cmd_rpm for s in plan_steps(parse_tob_plan_config(raw))][:3] == [10, 5, 1]


def test_resume_skips_finished_steps_and_whole_stacks() -> None:
    cfg = load_tob_plan_config(QUICK_PROTOCOL)
    steps = plan_steps(cfg)
    done = {s.step_id for s in steps[:7]}  # stack 0 complete, 2 steps of stack 1
    msgs = list(tob_plan(cfg, done=done))
    changes = [m.stack.index for m in msgs if isinstance(m, ChangeStack)]
    assert changes == list(range(1, 9))  # stack 0 not put on again
    started = [m.step.step_id for m in msgs if isinstance(m, StartStep)]
    assert started == [s.step_id for s in steps[7:]]
    for kind in (WaitSettled, Average):
        assert len([m for m in msgs if isinstance(m, kind)]) == 38
    assert estimate_plan_s(cfg, done) < estimate_plan_s(cfg)


def test_step_ids_are_stable_across_loads() -> None:
    a = [s.step_id for s in plan_steps(load_tob_plan_config(DEFAULT_PROTOCOL))]
    b = [s.step_id for s in plan_steps(load_tob_plan_config(DEFAULT_PROTOCOL))]
    assert a == b and len(set(a)) == len(a)


def test_plan_can_be_closed_midway() -> None:
    gen = tob_plan(load_tob_plan_config(QUICK_PROTOCOL))
    for _ in range(12):
        next(gen)
    gen.close()  # the runner closes it when a run aborts: no error, no more messages
    with pytest.raises(StopIteration):
        next(gen)
