# Settings of `rig analyze`: the torque-on-bit (TOB) model fitted to TOB against bottom speed
# for each WOB, the spectral estimate, the regenerative-effect check, stick-slip and whirl.
# Loaded and validated by rig.config.analysis. SI inside; keys carry their unit.

tob_fit:
  # Which model of `models` is fitted. The formula is an ASSUMPTION (the seed does not give
  # its fitted formula, see ../docs/regenerative-study.md and ../../shared/MODEL.md).
  model: stribeck_viscous
  # Fitted instead at a WOB with too few steps for `model` (a fit needs more steps than free
  # parameters, so that it has residual degrees of freedom and a covariance). null: no fit.
  fallback_model: stribeck_exp_viscous
  speed: bottom                  # bottom | top: which encoder's mean speed is the abscissa
  min_points: 4                  # fewer steps at one WOB than this: no fit for that WOB
  wob_group_gap_N: 100.0         # without stack numbers, steps whose mean WOB differ by less
                                 # than this (sorted neighbours) belong to one WOB
  models:
    # T(w) = Tc + (Ts - Tc) exp(-|w/ws|^delta) + b |w|     (Stribeck curve with a viscous term)
    stribeck_viscous:
      parameters:
        Tc_Nm:          {start: 10.0, min: 0.0,   max: 300.0}   # Coulomb (kinetic) level
        Ts_Nm:          {start: 15.0, min: 0.0,   max: 300.0}   # static (breakaway) level
        ws_rad_s:       {start: 1.0,  min: 0.01,  max: 50.0}    # Stribeck speed
        delta:          {start: 1.0,  min: 0.3,   max: 4.0}     # Stribeck exponent
        b_Nm_s_per_rad: {start: 0.5,  min: -20.0, max: 50.0}    # viscous slope
    # T(w) = Tc + (Ts - Tc) exp(-|w/ws|) + b |w|  (exponent fixed at 1: 4 parameters)
    stribeck_exp_viscous:
      parameters:
        Tc_Nm:          {start: 10.0, min: 0.0,   max: 300.0}
        Ts_Nm:          {start: 15.0, min: 0.0,   max: 300.0}
        ws_rad_s:       {start: 1.0,  min: 0.01,  max: 50.0}
        b_Nm_s_per_rad: {start: 0.5,  min: -20.0, max: 50.0}
    # T(w) = (mu_c + (mu_s - mu_c) exp(-gamma_b |w|)) W r_bit + b |w|   (Navarro-Lopez type,
    # friction coefficient times WOB W (the step's mean Fz) times the bit radius)
    friction_coefficient:
      constants:
        bit_radius_m: 0.038          # config/sim.yaml bit.radius_m (the rig's bit)
      parameters:
        mu_c:           {start: 0.3,  min: 0.0,   max: 5.0}
        mu_s:           {start: 0.4,  min: 0.0,   max: 5.0}
        gamma_b_s_per_rad: {start: 1.0, min: 0.001, max: 100.0}
        b_Nm_s_per_rad: {start: 0.5,  min: -20.0, max: 50.0}

spectra:
  window: hann
  detrend: linear
  segment_revolutions: 4         # Welch segment length in bit revolutions (resolution f_rot/4):
                                 # a 10 s window at 54 rpm still gives 3 averaged segments
  overlap: 0.5
  min_segment_s: 2.0             # never shorter segments than this
  max_frequency_Hz: 200.0        # spectra stored and drawn up to this

regenerative:
  # Index of a step: 10 log10(peak PSD within +-line_halfwidth_rel of n f_rot / median PSD of
  # the band n f_rot (1 +- floor_band_rel) without the peak's neighbourhood), in dB, the
  # larger of the WOB (Fz) and TOB (Mz) spectra. A step shows the effect when it exceeds
  # threshold_dB; it is not computed (null) when the spectrum cannot resolve n f_rot.
  threshold_dB: 10.0
  # ... and above the index that noise alone exceeds with this probability for the step's
  # estimate (a Welch value of K segments scatters like chi2(2K)/2K: with one segment, noise
  # passes 10 dB in about 1 % of the spectra). 0: the threshold alone.
  false_alarm: 1.0e-3
  line_halfwidth_rel: 0.04
  floor_band_rel: 0.5
  min_floor_bins: 6
  # A window too short for Welch averaging (the TOB runner averages over whole revolutions,
  # often 1-2): one periodogram over the window instead, whose bins are the harmonics of
  # f_rot; the index is then the n-th harmonic over the median of its neighbours (method
  # "harmonic" in the report).
  harmonic_fallback: true

stick_slip:
  # severity = (max - min) / mean of the bottom speed over the step's window
  threshold: 1.0                 # >= 1: the bit stops (stick-slip); reported as `stick_slip`
  smoothing_s: 0.01              # moving average before max/min (removes encoder noise)

whirl:
  min_radius_m: 5.0e-6           # mean orbit radius below this: no whirl (probe noise ~1 um)
  min_coherence: 0.5             # |net orbit angle| / total |orbit angle| below this: no whirl
  blocks_per_revolution: 32      # the orbit angle is followed on means of 1/32 revolution
  synchronous_tolerance: 0.05    # forward at |f_orbit / f_rot - 1| <= this: `synchronous`
                                 # (runout or unbalance turning with the bit, not whirl)
  orbit_sign: 1                  # +1: the probes' x->y rotation is the bit's positive rotation

figures:
  steps: true                    # one time-history + spectrum figure per step
  dpi: 90
