# lqr_controller: LQR motor-speed commands from the roll estimate (a managed node).
lqr_controller:
  ros__parameters:
    autostart: false                 # true: configure + activate at start (mode still applies)
    model_file: models/paper_t0.yaml # or an FVI result, e.g. an absolute path under bags/fvi/
    rig_file: rig.yaml               # design lead and moment gain, max speed (overridable here)
    mode: passive                    # passive (actuator held) or active
    design:
      preset: moderate               # moderate (eq. 7), aggressive (eq. 9) or custom
      r: 1.0
      design_units: paper            # Q weights deg, kN*m, mm (paper) or rad, N*m, m (si)
    travel_limit_m: 0.035            # inside the rig's 0.04 m end stops
    brake_distance_m: 0.005
    integral_limit_rad_s: 0.5
    estimate_timeout_s: 0.05
    actuator_timeout_s: 0.1
    estimate_max_age_s: 0.05         # older on arrival: dropped, never a command
    future_stamp_tolerance_s: 0.02   # inputs stamped further ahead of the clock: refused
    rate_check:                       # commands per second while active: WARN outside [min (1 - tol), max (1 + tol)]
      min_hz: 200.0                    # the LVDT sample rate
      max_hz: 200.0
      tolerance: 0.1
      window: 5                        # status periods (s) the rate is taken over
