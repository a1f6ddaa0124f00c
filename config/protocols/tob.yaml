# The torque-on-bit (TOB) characteristic experiment (seed, Section 3.2): rigid shaft; for each
# WOB disk stack the motor steps through the speeds, waits for steady state and averages TOB
# over whole bit revolutions. Loaded and validated by rig.config.plan before the motor moves.
# SI inside the software; rpm and kN only here, and every key carries its unit.
plan: tob
description: TOB against bit speed for 9 WOB stacks (0.85-2.19 kN) and 11 speeds (0.5-54 rpm)

# Disk stacks, in the order they are put on the BHA. Either `n_disks` (disks on the BHA; the
# nominal WOB comes from the disk catalogue of rig.yaml) or `wob_kN` (nominal WOB, mapped to the
# catalogue's disk count, which must match within half a disk).
stacks:
  n_disks: [0, 1, 2, 3, 4, 5, 6, 7, 8]

# Speed steps (top speed command). Denser at low speed, as in the seed.
speeds_rpm: [0.5, 1.0, 2.0, 3.5, 5.0, 7.5, 10.0, 15.0, 25.0, 40.0, 54.0]
order: ascending            # ascending | descending | both (up then down, for hysteresis)
repeats: 1                  # the whole sweep of a stack is repeated this many times
ramp_rpm_per_s: 10.0        # acceleration of the speed ramp between steps

# Steady state: over the last `window_s` of samples the mean of TOB and of the bottom speed moved
# less than the tolerance since the previous window, and their fitted slopes are below the slope
# tolerances. Tolerance = max(absolute, fraction * |mean|). Checked every `check_every_s` after
# `min_s`; a step not settled after `max_s` is averaged anyway and marked settled = false.
settle:
  window_s: 2.0
  check_every_s: 0.5
  min_s: 2.0
  max_s: 60.0
  tob: {tolerance_Nm: 0.5, tolerance_fraction: 0.03, slope_Nm_per_s: 0.5}
  bottom_speed: {tolerance_rpm: 0.05, tolerance_fraction: 0.03, slope_rpm_per_s: 0.1}

# Averaging over whole bit revolutions (bottom encoder): at least `min_revolutions` and at least
# `min_s`, ending on a whole revolution; `max_s` bounds it when the bit stalls.
averaging:
  min_revolutions: 1
  min_s: 5.0
  max_s: 300.0

# Static WOB check after each disk change: motor stopped, bit on rock, mean dynamometer Fz over
# `average_s` (after `settle_s`) against the stack's nominal value. `tolerance_fraction` bounds
# the change of Fz across the disk change against the change of nominal WOB (free of the charge
# amplifier's slow drift: Fz is read just before and just after the change);
# `absolute_tolerance_fraction` bounds the absolute reading, drift included (a Kistler charge
# amplifier drifts by a few hundred N per hour in operate mode; the simulated one 0.3 pC/s).
wob_check:
  settle_s: 1.0
  average_s: 2.0
  tolerance_fraction: 0.05
  absolute_tolerance_fraction: 0.25
  on_fail: abort            # abort | warn

# Interlocks (suspenders). Limits come from rig.yaml (limits:); these only say what to do.
interlocks:
  on_trip: continue         # torque/force over limit: quick stop, step tripped; continue | abort
  stale_timeout_s: 10.0     # a stale device pauses the run; abort safely after this long
  stop_timeout_s: 15.0      # longest wait for the motor to reach zero
  stick_slip_speed_fraction: 0.1   # bottom speed below this fraction of the top speed ...
  stick_slip_time_fraction: 0.02   # ... for more than this fraction of the window: stick-slip
  # after a trip: the motor stays stopped until it reports zero speed and every interlock
  # condition has been clear this long (then the operator confirms on the real rig)
  hold_off_s: 2.0
  max_trips_per_stack: 2    # more trips than this in one disk stack abort the run
  # which suspenders run (all by default), optionally with their action (trip | pause | abort):
  # suspenders: [force_torque, motor_torque, spindle, stale_devices, motor_fault]
