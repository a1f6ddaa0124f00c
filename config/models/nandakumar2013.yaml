# Drill-string model of Nandakumar & Wiercigroch (2013), Table 1 as reproduced in the seed
# (Wiercigroch et al., Procedia IUTAM 22 (2017), Table 1). Physical units; keys carry the unit.
# Loaded and validated by rig.config.model.load_model(). Each entry: value + note (its source).
# The lumped mass and inertia are BHA + one third of the drill-pipe (Table 1's M = 3.4e4 kg and
# I = 115.3 kg m^2 are these, rounded); they are computed unrounded from the parts below, which
# is what gives psi = 13.894 and beta = 1.5816 (Table 1 prints 13.90 and 1.58).
model: nandakumar2013
source: "Wiercigroch et al. 2017 (seed), Table 1; values adopted from Nandakumar & Wiercigroch 2013"
parameters:
  axial_stiffness_N_per_m:
    value: 7.0e+5
    note: "Table 1, Ka (drill-pipe axial stiffness)"
  torsional_stiffness_Nm_per_rad:
    value: 940.0
    note: "Table 1, Kt (drill-pipe torsional stiffness)"
  bha_mass_kg:
    value: 25000.0
    note: "Table 1, Mbha"
  drill_pipe_mass_kg:
    value: 28000.0
    note: "Table 1, Mdp"
  bha_inertia_kg_m2:
    value: 83.0
    note: "Table 1, Ibha"
  drill_pipe_inertia_kg_m2:
    value: 97.0
    note: "Table 1, Idp"
  drill_pipe_lumped_fraction:
    value: "1/3"
    note: "fraction of the pipe's mass and inertia lumped with the BHA: M = Mbha + Mdp/3 = 34333.3 kg, I = Ibha + Idp/3 = 115.33 kg m^2 (Table 1 rounds to 3.4e4 and 115.3)"
  bit_radius_m:
    value: 0.108
    note: "Table 1, a"
  wear_flat_length_m:
    value: 0.0012
    note: "Table 1, l (total wear-flat length over all blades)"
  rock_intrinsic_specific_energy_Pa:
    value: 6.0e+7
    note: "Table 1, eps (rock specific strength, 60 MPa)"
  contact_pressure_Pa:
    value: 6.0e+7
    note: "Table 1, sigma (maximum contact pressure at the wear flats, 60 MPa)"
  friction_coefficient:
    value: 0.6
    note: "Table 1, mu"
  cutter_inclination:
    value: 0.6
    note: "Table 1, xi"
  cutter_orientation_gamma:
    value: 1.0
    note: "gamma: not in Table 1; taken as 1, as is usual for this model (assumption)"
  axial_damping_ratio:
    value: 0.01
    note: "Table 1, zeta = Ca / (2 sqrt(Ka M)); Ca is derived from it"
  torsional_damping_ratio:
    value: 0.01
    note: "Table 1, kappa = Ct / (2 sqrt(Kt I)); Ct is derived from it"
  blades:
    value: 4
    note: "Table 1, n (uniformly spaced blades). Replace by blade_angles_deg: [a1, ..., an] (degrees, each > 0, summing to 360) for a non-uniform bit"
