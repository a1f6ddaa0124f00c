"""The driver suite (tests/test_drivers_suite.py) on a real SocketCAN vcan0, against the
simulated rig running as a separate process (tests.socketcan_support.SimulatedRigProcess).

On a lab PC everything runs in real time through ``rig.session.core.Session("socketcan:vcan0")``;
in the QEMU TCG guest the rig runs on a slowed clock (``TIME_SCALE``), see socketcan_support.
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import pytest

from tests.socketcan_support import (
    IN_GUEST,
    VcanRig,
    socketcan_ci_guard,  # noqa: F401  (autouse: a skip fails under CI=true)
    vcan_sim,  # noqa: F401  (fixture)
)
from tests.test_drivers_suite import DriverSuite

pytestmark = pytest.mark.socketcan


class TestDriversOnVcan(DriverSuite):
    """The whole driver suite over socketcan:vcan0 with the simulated rig in another process."""

    realtime = True
    # in the guest a frame's receive time is when the slow guest Python read it: up to ~35 ms
    # of rig time late at either end of the window (93 Hz measured for the 100 Hz motor over
    # 0.5 s in a quiet CI rehearsal), so a longer window and a wider bound there
    rate_tolerance = 0.10 if IN_GUEST else 0.05
    observe_s = 1.0  # rig seconds: 6.7 s of wall time each in the guest
    # host receive time minus device time: scheduling jitter (a QEMU guest under TCG on a
    # loaded 2-core host has been seen at 50.7 ms)
    max_time_spread_s = 0.15 if IN_GUEST else 0.05
    lost_fraction = 0.01

    @pytest.fixture
    def rig(self, vcan_sim: Any, rig_config: Any) -> Iterator[VcanRig]:  # noqa: F811
        vcan_sim.set_disk_stack(0)
        with VcanRig(vcan_sim, rig_config) as rig:  # clears a fault latched by a prior test
            yield rig
