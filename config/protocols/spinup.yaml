# Spin-up check of the rig (a second plan on the run engine, beside the TOB experiment): with
# the bit on the rock and the current disk stack, ramp the motor to each speed, hold it, and
# check the drive reports that speed. Every interlock (suspender) is watched as in `rig run tob`.
#   rig run spinup --protocol config/protocols/spinup.yaml
plan: spinup
description: ramp to 10, 30 and 54 rpm, hold 2 s each, drive speed within 1 rpm

speeds_rpm: [10.0, 30.0, 54.0]
ramp_rpm_per_s: 30.0        # acceleration of each ramp
hold_s: 2.0                 # hold at each speed before reading it
tolerance_rpm: 1.0          # |reported - commanded| at the end of the hold

interlocks:
  on_trip: abort            # a spin-up check stops at the first trip
  stale_timeout_s: 5.0
  stop_timeout_s: 10.0
  hold_off_s: 2.0
  max_trips_per_stack: 0
