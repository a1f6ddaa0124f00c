# Aberdeen Drill-string Dynamics Experimental Rig: bus, devices, calibration, limits, WOB disks.
# SI units inside the software; keys carry their unit. Loaded and validated by rig.config.
rig: aberdeen-ddrig
bus:
  spec: sim                 # sim | virtual:NAME | socketcan:can0 | socketcan:vcan0 | INTERFACE:CHANNEL
  bitrate_bps: 1000000
dbc: aberdeen.dbc           # relative to this file

# Which frames belong to which device. stale_periods: a device is stale after this many of
# its nominal periods without a data frame.
devices:
  motor:
    frames: [MOTOR_STATUS]
    command: MOTOR_CMD
    heartbeat: HB_MOTOR
  dynamometer:
    frames: [DYN_FXY, DYN_FZMZ]
    heartbeat: HB_DYNO
  top_encoder:
    frames: [ENC_TOP]
    heartbeat: HB_ENC_TOP
  bottom_encoder:
    frames: [ENC_BOT]
    heartbeat: HB_ENC_BOT
  eddy_probes:
    frames: [EDDY_XY]
    heartbeat: HB_EDDY
  lvdt:
    frames: [LVDT]
    heartbeat: HB_LVDT
  load_cell:
    frames: [LOADCELL]
    heartbeat: HB_LOADCELL
stale_periods: 5

calibration:
  dynamometer:              # Kistler 9272 sensitivities (charge per unit load); force = charge / sensitivity
    fx_pC_per_N: -7.8
    fy_pC_per_N: -7.8
    fz_pC_per_N: -3.5
    mz_pC_per_Nm: -160.0
    amplifier_range_pC: 80000.0   # charge amplifier full scale: beyond it a channel saturates
  top_encoder:
    counts_per_rev: 10000
  bottom_encoder:
    counts_per_rev: 10000
  lvdt:                     # position_m = gain_m_per_V * volts + offset_m (spindle travel 0-220 mm)
    gain_m_per_V: 0.022
    offset_m: 0.0
  eddy_probes:              # displacement_m = gain_m_per_V * volts + offset_m
    x_gain_m_per_V: 1.27e-4
    x_offset_m: -1.0e-3
    y_gain_m_per_V: 1.27e-4
    y_offset_m: -1.0e-3
  load_cell:                # force_N = gain_N_per_mV * millivolts + offset_N
    gain_N_per_mV: 500.0
    offset_N: 0.0

limits:
  speed_rpm: {min: 0.5, max: 1370.0}      # motor speed range of the rig; 0 = stopped
  acceleration_rpm_per_s: 120.0          # ramp limit the motor driver never exceeds
  quick_stop_decel_rpm_per_s: 2000.0
  motor_torque_Nm: 150.0
  tob_Nm: 150.0                          # dynamometer Mz interlock
  wob_N: {min: -5000.0, max: 20000.0}   # dynamometer Fz range
  lateral_force_N: 5000.0                # |Fx|, |Fy|
  spindle_travel_m: {min: 0.0, max: 0.220}
  spindle_margin_m: 0.005                # stop this close to either end of travel
  heartbeat_timeout_s: 0.2               # the drive stops itself without a host heartbeat

# The borehole the BHA turns in. Its radial clearance bounds the lateral orbit the eddy probes
# see (probe zero = the borehole axis); the live view draws it as a circle around the orbit.
# The simulated plant has its own copy, lateral.clearance_m in sim.yaml (a test keeps them equal).
borehole:
  clearance_m: 0.0008

# Weight on bit comes from the BHA's own weight plus steel disks stacked on it.
wob:
  bha_weight_N: 850.0                    # BHA + bit holder + bit resting on the rock, no disks
  disks_N: [167.5, 167.5, 167.5, 167.5, 167.5, 167.5, 167.5, 167.5, 167.5, 167.5, 167.5]
