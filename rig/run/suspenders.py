"""Suspenders: the interlocks as pluggable objects the run engine watches.

Each suspender has a condition (``holds(now)``, and ``Trip`` objects when it starts to hold),
an action (``trip``: quick stop, the step is marked tripped; ``pause``: quick stop, the step is
run again; ``abort``: the run ends safely) and a resume condition: the engine resumes only
when the motor reports zero speed, no suspender's condition has held for the hold-off, and
the operator confirmed (``rig.run.engine.TripPolicy``). Thresholds are the rig limits of
rig.yaml (``rig.config.plan.RigLimits``), read by the checks of ``rig.run.interlocks``: one
place. Which suspenders run, and with which action, is the protocol's
``interlocks.suspenders`` list (names of :data:`SUSPENDERS`, or mappings ``{name, action}``).

Fast path: a suspender on a sample stream (``attach``) reports its trip from inside the
driver callback, so the engine quick-stops within one clock chunk of the offending sample.
Slow path: ``poll(now)`` after every engine tick (stale devices, drive faults).
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Mapping, Sequence
from typing import Any

from rig.config.plan import RigLimits
from rig.errors import ConfigError
from rig.run.interlocks import ForceTorqueLimits, MotorFault, SpindleTravel, StaleDevices, Trip

Fire = Callable[[Trip], None]
Unsubscribe = Callable[[], None]
ACTIONS = ("trip", "pause", "abort")
#: A device must be stale this long before the run pauses (absorbs host scheduling jitter).
STALE_GRACE_S = 0.2


class Suspender:
    """Base class: no condition. Subclasses override the hooks they need."""

    name = "suspender"
    default_action = "trip"

    def __init__(self, action: str | None = None) -> None:
        self.action = action or self.default_action

    def attach(self, drivers: Mapping[str, Any], fire: Fire) -> list[Unsubscribe]:
        """Subscribe to the sample streams this suspender watches (fast path)."""
        return []

    def poll(self, now_s: float) -> Trip | None:
        """Checked after every engine tick (slow path)."""
        return None

    def holds(self, now_s: float) -> bool:
        """Does the condition hold now (since the last call)? Unknown counts as holding."""
        return False

    def on_stopped(self, operator: Any) -> bool:
        """The motor stopped after this suspender fired: may the run go on at all?"""
        return True

    def _as(self, trip: Trip) -> Trip:
        """The trip with this suspender's configured action."""
        from dataclasses import replace

        return trip if trip.action == self.action else replace(trip, action=self.action)


class _SampleLimit(Suspender):
    """A limit on one device's samples: fires on the first sample over it; holds while the
    latest sample is over it, if any sample since the last look was, or while the device is
    stale (unknown counts as holding; staleness is the driver's own rule, so a device whose
    frames come in bursts, or slower than the engine ticks, does not flicker "unknown")."""

    device = ""

    def __init__(self, action: str | None = None) -> None:
        super().__init__(action)
        self._over = False  # a sample over the limit since the last holds()
        self._last_over = False  # the latest sample was over the limit
        self._driver: Any = None  # no such device on this rig: never holds

    #: the sample fields :meth:`check_values` takes, in order
    fields: tuple[str, ...] = ()

    def check(self, sample: Any) -> Trip | None:
        return self.check_values(*(getattr(sample, name) for name in self.fields))

    def check_values(self, *values: Any) -> Trip | None:
        raise NotImplementedError

    def _may_trip(self, batch: Any) -> bool:
        """False only if no sample of ``batch`` (a ``drivers.SampleBatch``) can trip: a quick
        look at its extremes (``batch.extremes``, NaN when a value is NaN) before the
        per-sample checks; True is always safe."""
        return True

    def attach(self, drivers: Mapping[str, Any], fire: Fire) -> list[Unsubscribe]:
        driver = drivers.get(self.device)
        self._driver = driver
        if driver is None:
            return []
        check, check_values, fields = self.check, self.check_values, self.fields

        def on_sample(sample: Any) -> None:
            trip = check(sample)
            self._last_over = trip is not None
            if trip is not None:
                self._over = True
                fire(self._as(trip))

        may_trip = self._may_trip

        def on_batch(batch: Any) -> None:  # every sample of the batch, in order, as above
            trip = None
            if not may_trip(batch):
                self._last_over = False
                return
            cols = batch.lists()
            for values in zip(*[cols[name] for name in fields]):
                trip = check_values(*values)
                if trip is not None:
                    self._over = True
                    fire(self._as(trip))
            self._last_over = trip is not None

        return [driver.subscribe(on_sample, on_batch=on_batch)]

    def holds(self, now_s: float) -> bool:
        if self._driver is None:
            return False
        over, self._over = self._over, False
        if over or self._last_over:
            return True
        try:
            return bool(self._driver.is_stale(now_s))
        except Exception:
            return True


class ForceTorqueSuspender(_SampleLimit):
    """Dynamometer TOB (Mz), WOB (Fz) and lateral forces against the rig limits."""

    name = "force_torque"
    device = "dynamometer"

    def __init__(self, limits: RigLimits, action: str | None = None) -> None:
        super().__init__(action)
        self.limits = ForceTorqueLimits(limits)

    fields = ("t_s", "fz_N", "mz_Nm", "fx_N", "fy_N")

    def check_values(self, *values: Any) -> Trip | None:
        return self.limits.check_dynamometer(*values)

    def _may_trip(self, batch: Any) -> bool:
        # check_dynamometer's condition on the extremes; a NaN extreme (a column with a NaN)
        # fails every comparison below and so goes to the per-sample checks
        lim = self.limits
        tob, lat = lim.tob_limit_Nm, lim.lateral_N
        extremes = batch.extremes
        mz0, mz1 = extremes("mz_Nm")
        fz0, fz1 = extremes("fz_N")
        fx0, fx1 = extremes("fx_N")
        fy0, fy1 = extremes("fy_N")
        return not (mz1 <= tob and mz0 >= -tob and fz1 <= lim.wob_max_N
                    and fz0 >= lim.wob_min_N and fx1 <= lat and fx0 >= -lat
                    and fy1 <= lat and fy0 >= -lat)


class MotorTorqueSuspender(_SampleLimit):
    """The drive's motor torque against the rig limit."""

    name = "motor_torque"
    device = "motor"

    def __init__(self, limits: RigLimits, action: str | None = None) -> None:
        super().__init__(action)
        self.limits = ForceTorqueLimits(limits)

    fields = ("t_s", "torque_Nm")

    def check(self, s: Any) -> Trip | None:  # (a sample without a torque never trips)
        return self.limits.check_motor_torque(s.t_s, getattr(s, "torque_Nm", 0.0))

    def check_values(self, *values: Any) -> Trip | None:
        return self.limits.check_motor_torque(*values)

    def _may_trip(self, batch: Any) -> bool:
        # check_motor_torque's condition on the extremes (a NaN trips: it fails both)
        lim = self.limits.motor_torque_Nm
        low, high = batch.extremes("torque_Nm")
        return not (high <= lim and low >= -lim)


class SpindleSuspender(_SampleLimit):
    """The spindle (LVDT) near either end of its travel; the operator must reset it."""

    name = "spindle"
    device = "lvdt"

    def __init__(self, limits: RigLimits, action: str | None = None) -> None:
        super().__init__(action)
        self.travel = SpindleTravel(limits)

    fields = ("t_s", "position_m")

    def check_values(self, *values: Any) -> Trip | None:
        return self.travel.check(*values)

    def _may_trip(self, batch: Any) -> bool:
        # SpindleTravel.check's condition on the extremes (a NaN trips: it fails both)
        low, high = batch.extremes("position_m")
        return not (self.travel.low_m <= low and high <= self.travel.high_m)

    def on_stopped(self, operator: Any) -> bool:
        return bool(operator.reset_spindle())


class StaleDeviceSuspender(Suspender):
    """A device the plan needs stopped talking (for more than ``STALE_GRACE_S``)."""

    name = "stale_devices"
    default_action = "pause"

    def __init__(self, devices: Iterable[str], timeout_s: float,
                 action: str | None = None) -> None:
        super().__init__(action)
        self.stale = StaleDevices(devices, timeout_s)
        self.drivers: Mapping[str, Any] = {}
        self._since: float | None = None

    def attach(self, drivers: Mapping[str, Any], fire: Fire) -> list[Unsubscribe]:
        self.drivers = drivers
        self.stale = StaleDevices([d for d in self.stale.devices if d in drivers],
                                  self.stale.timeout_s)
        return []

    def _names(self, now_s: float) -> list[str]:
        health = {}
        for name in self.stale.devices:
            try:
                health[name] = bool(self.drivers[name].is_stale(now_s))
            except Exception:
                health[name] = True
        return self.stale.stale(health)

    def poll(self, now_s: float) -> Trip | None:
        names = self._names(now_s)
        if not names:
            self._since = None
            return None
        if self._since is None:
            self._since = now_s
        if now_s - self._since < STALE_GRACE_S:
            return None
        self._since = None
        return self._as(self.stale.trip(now_s, names))

    def holds(self, now_s: float) -> bool:
        return bool(self._names(now_s))


class MotorFaultSuspender(Suspender):
    """A fault latched by the drive (fault code, or the DBC's FAULT state)."""

    name = "motor_fault"
    default_action = "abort"

    def __init__(self, fault_code: Callable[[], int], action: str | None = None) -> None:
        super().__init__(action)
        self.fault_code = fault_code
        self.check = MotorFault().check

    def _code(self) -> int:
        try:
            return int(self.fault_code() or 0)
        except (TypeError, ValueError):
            return 0

    def poll(self, now_s: float) -> Trip | None:
        code = self._code()
        trip = self.check(now_s, code) if code else None
        return None if trip is None else self._as(trip)

    def holds(self, now_s: float) -> bool:
        return bool(self._code())


#: Every suspender by its config name, in the default order.
SUSPENDERS = ("force_torque", "motor_torque", "spindle", "stale_devices", "motor_fault")


def build_suspenders(
    entries: Sequence[Any] | None,
    limits: RigLimits,
    *,
    devices: Iterable[str],
    stale_timeout_s: float,
    fault_code: Callable[[], int],
    file: str = "<protocol>",
) -> list[Suspender]:
    """The suspenders of a protocol's ``interlocks.suspenders`` list (None: all, defaults)."""
    devices = tuple(devices)
    factories: dict[str, Callable[[str | None], Suspender]] = {
        "force_torque": lambda a: ForceTorqueSuspender(limits, a),
        "motor_torque": lambda a: MotorTorqueSuspender(limits, a),
        "spindle": lambda a: SpindleSuspender(limits, a),
        "stale_devices": lambda a: StaleDeviceSuspender(devices, stale_timeout_s, a),
        "motor_fault": lambda a: MotorFaultSuspender(fault_code, a),
    }
    return [factories[name](action) for name, action in parse_suspender_entries(entries, file)]


def parse_suspender_entries(entries: Sequence[Any] | None,
                            file: str = "<protocol>") -> list[tuple[str, str | None]]:
    """Validate ``interlocks.suspenders``: names, or ``{name, action}`` mappings."""
    if entries is None:
        return [(name, None) for name in SUSPENDERS]
    key = "interlocks.suspenders"
    if not isinstance(entries, list):
        raise ConfigError(file, key, "a list of suspender names", entries)
    out: list[tuple[str, str | None]] = []
    for i, entry in enumerate(entries):
        where = f"{key}[{i}]"
        action = None
        if isinstance(entry, Mapping):
            unknown = [k for k in entry if k not in ("name", "action")]
            if unknown:
                raise ConfigError(file, f"{where}.{unknown[0]}", "one of the keys name, action",
                                  "unknown key")
            action = entry.get("action")
            if action is not None and action not in ACTIONS:
                raise ConfigError(file, f"{where}.action", f"one of {', '.join(ACTIONS)}",
                                  action)
            entry = entry.get("name")
        if entry not in SUSPENDERS:
            raise ConfigError(file, where, f"one of {', '.join(SUSPENDERS)}", entry)
        if any(entry == name for name, _ in out):
            raise ConfigError(file, where, "each suspender once", entry)
        out.append((str(entry), action))
    return out
