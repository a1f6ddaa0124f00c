# A quick TOB characteristic: all 9 stacks, 5 speeds, short windows. What `make demo` and the
# end-to-end tests run (about 7 simulated minutes; under a minute of wall time accelerated).
# Same keys as tob.yaml (see there for what each means).
plan: tob
description: quick TOB characteristic, 9 WOB stacks (0.85-2.19 kN) x 5 speeds (4-54 rpm)

stacks:
  n_disks: [0, 1, 2, 3, 4, 5, 6, 7, 8]

speeds_rpm: [4.0, 8.0, 16.0, 30.0, 54.0]
order: ascending
repeats: 1
ramp_rpm_per_s: 30.0

settle:
  window_s: 0.5
  check_every_s: 0.25
  min_s: 0.5
  max_s: 15.0
  tob: {tolerance_Nm: 0.5, tolerance_fraction: 0.05, slope_Nm_per_s: 1.0}
  bottom_speed: {tolerance_rpm: 0.05, tolerance_fraction: 0.05, slope_rpm_per_s: 0.2}

averaging:
  min_revolutions: 1
  min_s: 1.0
  max_s: 90.0

wob_check:
  settle_s: 0.5
  average_s: 0.5
  tolerance_fraction: 0.05
  absolute_tolerance_fraction: 0.25
  on_fail: abort

interlocks:
  on_trip: continue
  stale_timeout_s: 5.0
  stop_timeout_s: 10.0
  stick_slip_speed_fraction: 0.1
  stick_slip_time_fraction: 0.02
