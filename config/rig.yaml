# The rig: the physical constants that several nodes model, stated once. sim_rig applies
# them, roll_estimator and lqr_controller model them (which parameter of which node takes
# which value: his_control/core/rig_description.py). A node's own parameter file, or -p,
# still overrides a value for that node alone. SI units.
rig:
  lever_arm_m: 0.5                 # each LVDT's distance from the roll centre (half track)
  lead_m_per_rev: 0.005            # ball screw (interp.: the paper gives none)
  moment_gain_nm_per_m: 1630.0     # g*km = 1.3e-3 kN*m/rad in the paper's units
  travel_limit_m: 0.04             # piston end stops, either side of centre
  max_speed_rad_s: 314.0           # motor speed limit, 3000 rpm
