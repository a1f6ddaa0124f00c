"""The torque-on-bit characteristic of the simulated plant (seed Sec. 3.2, Fig. 5 features).

Measured as the TOB runner measures it: steady state at each speed, mean dynamometer Mz from
the frames (decoded with cantools), for disk stacks below and above 1.10 kN.
"""

from __future__ import annotations

import itertools
from typing import Any

import numpy as np
import pytest

from tests.test_simrig_host import RPM, SimRigHost

STACKS = (0, 1, 2, 4, 8)  # 0.85, 1.02, 1.19, 1.52, 2.19 kN
SPEEDS_RPM = (0.5, 2.0, 5.0, 17.0, 35.0, 54.0)


def _curve(db: Any, rig_raw: dict[str, Any], stack: int) -> tuple[float, np.ndarray, np.ndarray]:
    sensitivity = rig_raw["calibration"]["dynamometer"]["mz_pC_per_Nm"]
    means, closed = [], []
    with SimRigHost(db, rig_raw, seed=11, stack=stack) as host:
        host.keep = False
        host.drive(20.0, 3.0)  # cut a bottom-hole profile first
        for rpm in SPEEDS_RPM:
            host.keep = False
            host.drive(rpm, 2.0)
            host.keep = True
            host.clear()
            host.run(1.0)
            mz = host.decoded("DYN_FZMZ")["Dyn_MzCharge"] / sensitivity
            bottom = host.decoded("ENC_BOT")["EncBot_Speed"]
            assert bottom.mean() == pytest.approx(rpm * RPM, rel=0.02)
            means.append(mz.mean())
            closed.append(host.rig.params.steady_tob_Nm(host.rig.wob_static_N, rpm * RPM))
        return host.rig.wob_static_N, np.array(means), np.array(closed)


@pytest.fixture(scope="module")
def curves(request: pytest.FixtureRequest) -> dict[int, tuple[float, np.ndarray, np.ndarray]]:
    db = request.getfixturevalue("db")
    rig_raw = request.getfixturevalue("rig_raw")
    return {stack: _curve(db, rig_raw, stack) for stack in STACKS}


def test_tob_matches_the_documented_characteristic(curves: dict[int, Any]) -> None:
    for stack, (_, measured, closed) in curves.items():
        assert measured == pytest.approx(closed, rel=0.01, abs=0.05), stack


def test_tob_values_are_of_the_seeds_order(curves: dict[int, Any]) -> None:
    everything = np.concatenate([m for _, m, _ in curves.values()])
    assert 5.0 <= everything.min() and everything.max() <= 40.0


def test_tob_grows_with_wob_at_every_speed(curves: dict[int, Any]) -> None:
    ordered = [curves[s][1] for s in sorted(curves)]
    for lower, higher in itertools.pairwise(ordered):
        assert np.all(higher > lower + 0.5)


def test_tob_is_flat_below_1_10_kN(curves: dict[int, Any]) -> None:
    for wob, measured, _ in curves.values():
        if wob < 1100.0:
            assert np.ptp(measured) < 0.02 * measured.mean()


def test_tob_first_falls_then_rises_with_speed_above_1_10_kN(curves: dict[int, Any]) -> None:
    for wob, measured, _ in curves.values():
        if wob <= 1100.0:
            continue
        low = int(np.argmin(measured))
        assert 0 < low < len(measured) - 1  # the minimum is inside the speed range
        assert np.all(np.diff(measured[: low + 1]) < 0)  # falls
        assert np.all(np.diff(measured[low:]) > 0)  # then rises
        depth = min(measured[0], measured[-1]) - measured[low]
        assert depth > 0.01 * measured[low]  # a real dip, well above the noise of the means
