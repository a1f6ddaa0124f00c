"""The flexible-shaft simulated rig's regimes, seen through its encoder frames and drivers:
stick-slip (the bit stops repeatedly while the top turns) at low speed and high WOB, none at
high speed, none below the wear-flat capacity (where the torque does not fall with speed)."""

from __future__ import annotations

import pytest

from rig.run.shaft_regimes import STUCK_RPM, flexible_shaft_run, stick_slip_stats

HIGH_STACK = 8   # 2.19 kN (config/rig.yaml)


@pytest.fixture(scope="module")
def runs():  # type: ignore[no-untyped-def]
    return {key: flexible_shaft_run(n, rpm, duration_s=8.0)
            for key, (n, rpm) in {"slow": (HIGH_STACK, 10.0), "fast": (HIGH_STACK, 60.0),
                                  "light": (0, 10.0)}.items()}


def test_stick_slip_at_low_speed_and_high_wob(runs) -> None:  # type: ignore[no-untyped-def]
    run = runs["slow"]
    stats = stick_slip_stats(run)
    assert run.wob_N > 2000
    assert stats.stick_slip and stats.stick_episodes >= 3
    assert 0.1 < stats.stuck_fraction < 0.9
    # the top keeps turning near its command, the bottom overshoots it in the slip phase
    assert stats.top_min_rpm > 0.8 * run.speed_cmd_rpm
    assert stats.bottom_max_rpm > 2.0 * run.speed_cmd_rpm
    assert abs(run.bottom_rpm.mean() / run.top_rpm.mean() - 1) < 0.1


def test_no_stick_slip_at_high_speed(runs) -> None:  # type: ignore[no-untyped-def]
    stats = stick_slip_stats(runs["fast"])
    assert stats.stuck_fraction == 0.0 and not stats.stick_slip
    assert stats.bottom_min_rpm > 0.9 * runs["fast"].speed_cmd_rpm


def test_no_stick_slip_below_the_wear_flat_capacity(runs) -> None:  # type: ignore[no-untyped-def]
    stats = stick_slip_stats(runs["light"])
    assert runs["light"].wob_N < 1100
    assert stats.bottom_min_rpm > STUCK_RPM and not stats.stick_slip
