"""ONE driver suite, run against every way of putting a simulated rig on a bus.

:class:`DriverSuite` holds the tests; they are written against the ``rig`` fixture: an object
with the session API (``drivers``, ``motor``, ``sleep(dt)``, ``now()``; optionally
``set_disk_stack(n)`` and ``sim``), on whose bus a simulated rig is running. Subclasses
provision it:

- :class:`TestDriversOnFakeRig`: in-process virtual bus, accelerated, the cantools-encoded
  ``FakeRig`` of conftest (exact values known: adds exact checks);
- :class:`TestDriversOnSimulatedRig`: in-process virtual bus, accelerated, ``sim.rig``;
- the vcan harness subclasses it for ``socketcan:vcan0`` with ``rig sim`` in another process
  (override the ``rig`` fixture, set ``realtime = True`` and the tolerances
  ``rate_tolerance``, ``max_time_spread_s``, ``lost_fraction``; override
  :meth:`DriverSuite.suspend_heartbeat` if needed). Waits go through :meth:`wait_until`.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator
from typing import Any

import pytest

from rig.session.core import Session
from tests.conftest import FakeRig

RPM_PER_RAD_S = 60.0 / (2.0 * math.pi)

#: Nominal sample rates of each device (Hz), from the DBC cycle times.
EXPECTED_HZ = {"motor": 100.0, "dynamometer": 1000.0, "top_encoder": 500.0,
               "bottom_encoder": 500.0, "eddy_probes": 500.0, "lvdt": 100.0, "load_cell": 100.0}


class DriverSuite:
    """Tests of the drivers against a bus on which a simulated rig is running."""

    realtime = False
    #: relative tolerance of measured rates (accelerated: exact schedule; real time: jitter)
    rate_tolerance = 0.02
    #: how long to let data flow before rate checks, in the clock's seconds
    observe_s = 1.0
    #: allowed spread of (host receive time - device sample time) over half a second
    max_time_spread_s = 1e-6
    #: allowed fraction of lost frames (accelerated: none)
    lost_fraction = 0.0

    @pytest.fixture
    def rig(self) -> Iterator[Any]:  # pragma: no cover - provided by subclasses
        raise NotImplementedError("subclasses provide the rig fixture")

    # ----- helpers subclasses may override ---------------------------------------------
    def wait_until(self, rig: Any, condition: Callable[[], bool], timeout_s: float,
                   step_s: float = 0.05) -> bool:
        """Sleep on the rig's clock until ``condition()`` or ``timeout_s``; returns it."""
        waited = 0.0
        while not condition():
            if waited >= timeout_s:
                return False
            rig.sleep(step_s)
            waited += step_s
        return True

    def suspend_heartbeat(self, rig: Any) -> None:
        """Stop the host heartbeat (MOTOR_CMD frames) without any other command."""
        rig.motor.suspend_heartbeat()

    def count_samples(self, rig: Any, duration_s: float) -> dict[str, list[Any]]:
        samples: dict[str, list[Any]] = {name: [] for name in EXPECTED_HZ}
        removers = [rig.drivers[name].subscribe(samples[name].append) for name in EXPECTED_HZ]
        rig.sleep(duration_s)
        for remove in removers:
            remove()
        return samples

    # ----- the suite ------------------------------------------------------------------
    def test_every_device_is_present_at_its_rate(self, rig):
        samples = self.count_samples(rig, self.observe_s)
        for name, expected in EXPECTED_HZ.items():
            got = samples[name]
            assert len(got) >= 2, f"{name}: no samples"
            rate = (len(got) - 1) / (got[-1].rx_time_s - got[0].rx_time_s)
            assert rate == pytest.approx(expected, rel=self.rate_tolerance), name
            assert rig.drivers[name].node_state is not None, f"{name}: no heartbeat"
            assert not rig.drivers[name].is_stale(rig.now()), name

    def test_sample_times_follow_the_device_counters(self, rig):
        samples = self.count_samples(rig, 0.5)
        for name, expected in EXPECTED_HZ.items():
            t = [s.t_s for s in samples[name]]
            k = [round((b - a) * expected) for a, b in zip(t, t[1:])]
            assert all(step >= 1 for step in k), name
            lost = rig.drivers[name].health.lost
            assert sum(step - 1 for step in k) <= lost, name
            for a, b in zip(t, t[1:]):  # exact multiples of the period
                assert (b - a) * expected == pytest.approx(round((b - a) * expected), abs=1e-6)
            # device time and host receive time agree (up to transport delay and jitter)
            offsets = [s.rx_time_s - s.t_s for s in samples[name]]
            assert max(offsets) - min(offsets) < self.max_time_spread_s, name

    def test_no_frames_lost_no_errors_and_everything_accounted(self, rig):
        rig.sleep(self.observe_s)
        drivers = rig.drivers
        assert drivers.accounted() == drivers.health.received > 0
        for driver in drivers:
            h = driver.health
            assert h.decode_errors == 0 and h.wrong_length == 0, driver.name
            assert h.lost <= self.lost_fraction * h.frames, driver.name
            if not self.realtime:
                assert h.duplicates == 0, driver.name
        assert drivers.health.error_frames == 0

    def test_readings_are_physical(self, rig, rig_config):
        rig.sleep(0.5)
        d = rig.drivers
        dyn = d.dynamometer.latest
        assert rig_config.limits.wob_N.min < dyn.fz_N < rig_config.limits.wob_N.max
        assert dyn.fz_N > 0.5 * rig_config.wob_for_stack_N(0)  # at least the BHA, roughly
        assert abs(dyn.mz_Nm) < rig_config.limits.tob_Nm
        travel = rig_config.limits.spindle_travel_m
        assert travel.min <= d.lvdt.latest.position_m <= travel.max
        eddy = d.eddy_probes.latest
        assert abs(eddy.x_m) < 0.01 and abs(eddy.y_m) < 0.01
        for driver in d:
            assert driver.health.out_of_range == 0, driver.name

    def test_motor_follows_the_speed_command(self, rig, rig_config):
        motor = rig.motor
        motor.enable()
        assert motor.set_speed_rpm(30.0) == 30.0
        ramp_s = 30.0 / rig_config.limits.acceleration_rpm_per_s

        def at_speed() -> bool:
            latest = motor.latest
            return latest is not None and abs(latest.speed_rpm - 30.0) < 1.5

        assert self.wait_until(rig, at_speed, timeout_s=ramp_s + 3.0)
        rig.sleep(0.5)
        top = rig.drivers.top_encoder.latest
        assert top.speed_rpm == pytest.approx(30.0, abs=2.0)
        # the encoder angle advances at the speed it reports
        a0, t0 = top.angle_rad, top.t_s
        rig.sleep(0.5)
        top = rig.drivers.top_encoder.latest
        assert (top.angle_rad - a0) / (top.t_s - t0) == pytest.approx(30.0 / RPM_PER_RAD_S,
                                                                      rel=0.1)
        assert motor.latest.fault_code == 0

    def test_acceleration_is_limited(self, rig, rig_config):
        motor = rig.motor
        motor.enable()
        motor.set_speed_rpm(60.0)
        speeds: list[tuple[float, float]] = []
        remove = motor.subscribe(lambda s: speeds.append((s.t_s, s.speed_rpm)))
        rig.sleep(0.2)
        remove()
        limit = rig_config.limits.acceleration_rpm_per_s
        (t0, v0), (t1, v1) = speeds[0], speeds[-1]
        assert (v1 - v0) / (t1 - t0) <= limit * 1.15 + 5.0

    def test_quick_stop_brings_the_motor_to_zero(self, rig, rig_config):
        motor = rig.motor
        motor.enable()
        motor.set_speed_rpm(40.0)
        assert self.wait_until(rig, lambda: motor.latest is not None
                               and motor.latest.speed_rpm > 35.0, timeout_s=3.0)
        motor.quick_stop()
        assert self.wait_until(rig, lambda: abs(motor.latest.speed_rpm) < 0.5, timeout_s=1.0)

    def test_drive_stops_without_host_heartbeat(self, rig, rig_config):
        motor = rig.motor
        motor.enable()
        motor.set_speed_rpm(20.0)
        assert self.wait_until(rig, lambda: motor.latest is not None
                               and motor.latest.speed_rpm > 18.0, timeout_s=3.0)
        self.suspend_heartbeat(rig)
        timeout = rig_config.limits.heartbeat_timeout_s
        rig.sleep(timeout * 0.5)
        assert motor.latest.speed_rpm > 15.0  # not yet
        assert self.wait_until(rig, lambda: abs(motor.latest.speed_rpm) < 0.5,
                               timeout_s=timeout + 1.0)
        assert motor.latest.fault_code != 0 or motor.latest.state in (3, 4)

    def test_disk_stack_sets_the_wob(self, rig, rig_config):
        if getattr(rig, "sim", None) is None:
            pytest.skip("the rig's disks cannot be changed from here")
        for n in (0, 4):
            rig.set_disk_stack(n)
            rig.sleep(1.0)
            fz = [rig.drivers.dynamometer.latest.fz_N]
            assert fz[0] == pytest.approx(rig_config.wob_for_stack_N(n), rel=0.05, abs=20.0)


# ----- in-process subclasses ---------------------------------------------------------------
class TestDriversOnFakeRig(DriverSuite):
    """Virtual bus, accelerated, the cantools-encoded FakeRig: exact values known."""

    @pytest.fixture
    def rig(self, rig_config) -> Iterator[Session]:
        with Session("sim", config=rig_config, rig_factory=lambda *a: FakeRig(*a)) as session:
            yield session

    def test_exact_values(self, rig, rig_config):
        rig.set_disk_stack(3)
        rig.sleep(0.1)
        d = rig.drivers
        cal = rig_config.calibration
        fz_res = 2.5 / abs(cal["dynamometer"]["fz_pC_per_N"])
        assert d.dynamometer.latest.fz_N == pytest.approx(rig_config.wob_for_stack_N(3),
                                                          abs=fz_res)
        assert d.dynamometer.latest.mz_Nm == pytest.approx(FakeRig.tob_Nm, abs=0.02)
        assert d.dynamometer.latest.fx_N == pytest.approx(FakeRig.fx_N, abs=0.33)
        assert d.dynamometer.latest.fy_N == pytest.approx(FakeRig.fy_N, abs=0.33)
        assert d.lvdt.latest.position_m == pytest.approx(FakeRig.position_m, abs=1e-6)
        assert d.eddy_probes.latest.x_m == pytest.approx(FakeRig.x_m, abs=1e-7)
        assert d.eddy_probes.latest.y_m == pytest.approx(FakeRig.y_m, abs=1e-7)
        assert d.load_cell.latest.force_N == pytest.approx(FakeRig.load_N, abs=0.05)
        assert d.dynamometer.latest.t_s == pytest.approx(rig.now())

    def test_commands_arrive_at_the_command_period(self, rig):
        rig.sleep(1.0)
        assert rig.sim.commands_received == pytest.approx(50, abs=1)


def _simulated_rig_available() -> bool:
    try:
        from sim.rig import SimulatedRig  # noqa: F401
    except ImportError:
        return False
    return True


@pytest.mark.skipif(not _simulated_rig_available(), reason="sim.rig.SimulatedRig not there yet")
class TestDriversOnSimulatedRig(DriverSuite):
    """Virtual bus, accelerated, the project's simulated rig."""

    @pytest.fixture
    def rig(self, rig_config) -> Iterator[Session]:
        with Session("sim", config=rig_config, seed=3) as session:
            yield session
