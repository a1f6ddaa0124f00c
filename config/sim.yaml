# Simulated plant of the Aberdeen Drill-string Dynamics Experimental Rig (sim.rig.SimulatedRig).
# Sources: "seed" = Wiercigroch et al., Procedia IUTAM 22 (2017); "Table 1" = its Table 1 (the
# field-scale drill-string of Nandakumar & Wiercigroch 2013, not the lab rig). A value marked
# ASSUMPTION has no source: it was chosen to give plausible rig behaviour and can be replaced
# by a measured one without code changes.
# SI units inside; keys carry their unit (rpm only where the key says so). Loaded and validated
# by rig.config.sim.load_plant_config(). Calibration, limits and the WOB disk catalogue are NOT
# here: they come from config/rig.yaml (the same numbers the drivers use).
#
# Sign conventions:
#   - rotation: positive = forward (drilling) rotation, seen by both encoders;
#   - axial position U of the bit: positive DOWN (into the rock), 0 at the rock surface at start;
#   - LVDT: spindle position along its travel, measured DOWNWARD from the top of travel:
#     position_m = spindle.initial_position_m + U, so drilling (ROP > 0) makes the LVDT
#     position (and its voltage) INCREASE;
#   - dynamometer: Fz > 0 compressive (WOB), Mz > 0 the torque on bit resisting forward rotation.
plant: aberdeen-ddrig-sim

time:
  substep_s: 0.0005           # plant integration step (sim.model's RK4 step with located switches; numerics): halving it moved the mean TOB by < 1e-5 (relative) in steady drilling, 1.1 % in flexible-shaft stick-slip over 4 s (issue-14 note)
  tick_s: 0.001               # sample grid of every device (all DBC cycle times are multiples of it; config/aberdeen.dbc)

motor:                        # speed-controlled drive (PI speed loop on the top speed)
  inertia_kg_m2: 0.05         # ASSUMPTION
  max_speed_rpm: 1370.0       # seed Sec. 3.1: the motor turns 0.5-1370 rpm
  max_torque_Nm: 150.0        # ASSUMPTION (the dynamometer's range is 0-200 N m, seed Sec. 3.1)
  max_accel_rpm_per_s: 2000.0 # ASSUMPTION; the drive's own ramp limit; MotorCmd_Accel is capped by it (0 = use this)
  quick_stop_decel_rpm_per_s: 2000.0  # ASSUMPTION; quick stop, faults, and disable (brake to standstill, then power off)
  speed_kp_Nm_s_per_rad: 100.0  # ASSUMPTION (controller tuning)
  speed_ki_Nm_per_rad: 2000.0   # ASSUMPTION (controller tuning)
  watchdog_timeout_s: 0.2     # project design (docs/ARCHITECTURE.md): quick stop + fault HEARTBEAT_LOST when MotorCmd_Heartbeat does not change
  viscous_loss_Nm_s_per_rad: 0.02   # ASSUMPTION

shaft:
  kind: rigid                 # rigid (the TOB-characteristic configuration, seed Sec. 3.2) | flexible (seed Sec. 3.1)
  pipe_inertia_kg_m2: 0.01    # ASSUMPTION
  flexible:                   # used only with kind: flexible
    stiffness_Nm_per_rad: 8.0   # ASSUMPTION (the seed gives no value); with the BHA it sets the torsional period
    damping_Nm_s_per_rad: 0.2   # ASSUMPTION

bha:
  inertia_kg_m2: 0.25         # ASSUMPTION; BHA + bit holder + bit
  disk_inertia_kg_m2: 0.06    # ASSUMPTION; each steel WOB disk
  # BHA mass follows from the dead weight of the stack (rig.yaml wob) divided by g.

bit:                          # commercial drag bit with 5 unevenly spaced blades (seed Sec. 3.2 and Fig. 6: 5 blades, uneven)
  radius_m: 0.038             # ASSUMPTION (the seed gives no bit size for the rig)
  # ASSUMPTION: the seed's Fig. 6 shows a 5-blade bit with uneven spacing but gives no angles;
  # these are an illustrative uneven set (angle each blade trails its predecessor; sum 360)
  blade_spacing_deg: [66.0, 78.0, 70.0, 74.0, 72.0]
  profile_cells: 4096         # bottom-hole profile grid over one revolution (power of two; sim.model's profile)

rock:                         # bit-rock law of Detournay & Defourny / Richard et al. (seed Eqs 1-3; sim.model._kernel_bitrock)
  intrinsic_specific_energy_Pa: 1.5e+8    # eps; ASSUMPTION (Table 1 has 60 MPa for its rock); sets the depth of cut per revolution (ROP), not the cutting torque
  cutter_inclination: 1.0                  # xi: Wc = xi eps a d; ASSUMPTION (Table 1 has 0.6)
  contact_strength_Pa: 6.0e+7              # sigma; Table 1 (60 MPa)
  wear_flat_length_m: 4.8245614e-4         # l: chosen so that Wf_max = sigma a l = 1.10 kN, the WOB below which the seed's Fig. 5 is flat (a tuning ASSUMPTION)
  friction_coefficient: 0.4                # mu of the wear-flat contact; ASSUMPTION (Table 1 has 0.6)
  cutter_orientation_gamma: 1.0            # gamma; ASSUMPTION (not in Table 1; taken as 1, as config/models/nandakumar2013.yaml does)
  contact_damping_N_s_per_m: 1.5e+5        # ASSUMPTION; rock holder/dynamometer damping of axial vibration (about the mean ROP)
  mean_rop_filter_s: 0.5                   # ASSUMPTION; time constant of the mean penetration rate the damping acts about
  heterogeneity: 0.03                      # ASSUMPTION; rock heterogeneity: the cutting torque is a^2 eps d / 2 x (1 + h x(t)),
  heterogeneity_time_s: 0.01               # ASSUMPTION; x(t) an Ornstein-Uhlenbeck process of unit variance, this correlation time
                                           # (zero mean: the steady characteristic below is unchanged)

# The bit-rock law's cutting-face friction term (sim.model._kernel_bitrock, where it is
# documented). Stick is the model's set-valued law with located switches (no stick window). What gives the seed's Fig. 5 (Sec. 3.2) on this plant:
#   - TOB grows with WOB: EMERGES from the law (seed Eqs 1-3): under a dead weight W the wear
#     flats carry Wcontact = min(W, Wf_max), the cutters Wc = W - Wcontact = xi eps a d, and
#     T = a^2 eps d / 2 + mu gamma a Wcontact / 2 + Tcf grows with W;
#   - flat TOB below 1.10 kN: ASSUMED, by choosing Wf_max = sigma a l = 1.10 kN (rock.wear_flat_length_m):
#     below it nothing is cut and T = mu gamma a W / 2 at every speed;
#   - the fall and then rise of TOB with speed above 1.10 kN: ASSUMED, the named term
#     Tcf = gamma a Wc / 2 * mu_cf(w), mu_cf(w) = dmu exp(-(|w|/w_s)^delta) + c_v |w|
#     (velocity-weakening plus viscous cutting-face friction; NOT in the seed's model; all four
#     values below are ASSUMPTIONS), minimum where dmu/w_s exp(-|w|/w_s) = c_v, about 17 rpm.
# In steady state d = Wc/(xi eps a), so T(W, w) has a closed form (PlantParams.steady_tob_Nm,
# built from the same law; tests compare with it). Values at 0.5/17/54 rpm: 0.85 kN:
# 6.5/6.5/6.5 N m; 1.52 kN: 20.2/18.1/20.0; 2.19 kN: 39.0/33.8/38.5.
torque_characteristic:
  model: cutting-face-friction      # the name of the law's term (sim.model._kernel_bitrock)
  stribeck_dmu: 0.5                 # dmu; ASSUMPTION
  stribeck_speed_rad_s: 1.0         # w_s; ASSUMPTION
  stribeck_exponent: 1.0            # delta; ASSUMPTION
  viscous_coefficient_s_per_rad: 0.08   # c_v; ASSUMPTION

spindle:
  initial_position_m: 0.030         # ASSUMPTION; LVDT position at start (travel 0-220 mm: seed Sec. 3.1)

lateral:                            # ASSUMPTIONS (a kinematic model, not the seed's): BHA lateral motion seen by the eddy probes, forward synchronous whirl
  centre_x_m: 0.0002                # static offset of the BHA centre in the borehole
  centre_y_m: -0.0001
  imbalance_eccentricity_m: 0.0002  # e_u: whirl radius r = e_u q^2 / sqrt((1-q^2)^2 + (2 zeta q)^2), q = w/w_n
  natural_frequency_rad_s: 19.0
  damping_ratio: 0.1
  clearance_m: 0.0008               # the orbit radius never exceeds it (BHA touches the borehole wall)
  compliance_m_per_N: 2.0e-7        # extra displacement per N of lateral bit force

load_cell:
  filter_s: 0.05                    # ASSUMPTION; the load cell sees the static (low-passed) axial load on the bit

sensors:                            # ASSUMPTIONS (no datasheet values): white noise (1 sigma) added before quantisation, in physical units
  dynamometer:
    fx_noise_N: 2.0
    fy_noise_N: 2.0
    fz_noise_N: 3.0
    mz_noise_Nm: 0.05
    drift_pC_per_s: {fx: 0.2, fy: 0.2, fz: 0.3, mz: 0.05}   # charge-amplifier drift (leakage)
    fz_resonance_Hz: 0.0            # 0 = none (the 9272 resonance is above the sample rate)
  encoders:
    speed_noise_rad_s: 0.002
  eddy_probes:
    noise_V: 0.002
  lvdt:
    noise_V: 0.0002
  load_cell:
    noise_mV: 0.005
  motor:
    speed_noise_rpm: 0.1
    torque_noise_Nm: 0.05

initial_stack: 0                     # disks on the BHA at start

# Faults injected at given simulated times: name, at_s, optional duration_s, device and parameters.
# Names: dropped_frames (fraction), stuck_sensor, noise_burst (factor), torque_spike (amplitude_Nm),
# silent_node, late_frames (delay_s), bus_off. Devices as in rig.yaml (motor, dynamometer,
# top_encoder, bottom_encoder, eddy_probes, lvdt, load_cell); bus_off without device = every node.
faults: []
