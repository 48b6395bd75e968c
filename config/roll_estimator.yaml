# roll_estimator: Kalman roll estimator on the identified plant (DESIGN.md section 4).
# SI units unless the name says otherwise. Every float has a decimal point (ROS refuses an
# integer for a double). Live: the noises, the gate, the jump test, the timeouts, the pairing
# tolerance, the initial sigmas and the piston extrapolation; the rest take effect at start only.
roll_estimator:
  ros__parameters:
    model_file: models/paper_t0.yaml    # plant, looked up in this config folder
    rig_file: rig.yaml                  # lever arm, lead, moment gain (a value here overrides)
    piston_speed_source: state          # state (his_piston velocity, else command), command, none
    max_extrapolation_s: 0.05           # then the piston is held
    piston_range_m: 0.1                 # positions beyond +/- this are refused
    pair_tolerance_s: 0.001             # left/right stamps paired within this
    # Measured roll noise, 1 sigma: set for the simulated LVDTs (sim_rig.yaml: 0.01 V at
    # 100 V/m = 1e-4 m each, lever arm 0.5 m): sqrt(2) * 1e-4 m / (2 * 0.5 m). Other sensors:
    # their own figure.
    measurement_noise_rad: 0.000141421356
    process_noise_nm_sqrt_s: 0.2        # white moment through B: sqrt of (N*m)^2*s
    estimate_disturbance: true          # roll actuator moment as a random-walk state
    disturbance_random_walk_nm_per_sqrt_s: 10.0
    initial_roll_sigma_rad: 0.1
    initial_rate_sigma_rad_s: 1.0
    initial_disturbance_sigma_nm: 100.0 # also the prior sigma of a jump of d
    gate_sigma: 5.0                     # normalised innovation gate
    outlier_timeout_s: 0.05             # every measurement rejected this long: restart
    jump_window_s: 0.05                 # onsets of a step of d (a drop) searched this far back
    jump_confirm_s: 0.025               # declared once seen this long (T0 undershoots 18 ms)
    jump_sigma: 5.0                     # evidence needed: 2 ln(Bayes factor) >= this^2
    jump_outlier_sigma: 3.0             # a rejected measurement costs no-jump this^2, not its NIS
    warmup_updates: 10                  # accepted measurements before the estimate is valid
    measurement_timeout_s: 0.05         # then predict only
    invalid_timeout_s: 0.5              # then estimate_valid = 0
    predict_rate_hz: 100.0              # predictions while measurements are missing
    future_stamp_tolerance_s: 0.02      # inputs stamped further ahead of the clock: refused
    rate_check:                       # estimates per second: WARN outside [min (1 - tol), max (1 + tol)]
      min_hz: 200.0                    # the LVDT sample rate
      max_hz: 200.0
      tolerance: 0.1
      window: 5                        # status periods (s) the rate is taken over
