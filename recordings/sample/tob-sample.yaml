# The protocol of the sample recording (recordings/sample/README.md): 2 WOB stacks x 2 speeds,
# short windows (0.5 s), fast ramps. Same keys as config/protocols/tob.yaml.
plan: tob
description: sample session, 2 WOB stacks x 2 speeds (the recording under recordings/sample)

stacks:
  n_disks: [0, 4]

speeds_rpm: [40.0, 54.0]
order: ascending
repeats: 1
ramp_rpm_per_s: 120.0

settle:
  window_s: 0.5
  check_every_s: 0.25
  min_s: 0.5
  max_s: 15.0
  tob: {tolerance_Nm: 0.5, tolerance_fraction: 0.05, slope_Nm_per_s: 1.0}
  bottom_speed: {tolerance_rpm: 0.05, tolerance_fraction: 0.05, slope_rpm_per_s: 0.2}

averaging:
  min_revolutions: 1
  min_s: 0.5
  max_s: 90.0

wob_check:
  settle_s: 0.25
  average_s: 0.25
  tolerance_fraction: 0.05
  absolute_tolerance_fraction: 0.25
  on_fail: abort

interlocks:
  on_trip: continue
  stale_timeout_s: 5.0
  stop_timeout_s: 10.0
  stick_slip_speed_fraction: 0.1
  stick_slip_time_fraction: 0.02
