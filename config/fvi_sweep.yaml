# fvi_sweep: forced vibration identification (DESIGN.md section 5). SI units unless the name
# says otherwise. Managed node: nothing moves until it is activated (or autostart: true).
fvi_sweep:
  ros__parameters:
    excitation: stepped          # stepped (one sine per frequency) or multisine (all at once)
    count: 20                    # frequencies (stepped) or lines (multisine), log-spaced
    f_min_hz: 0.1                # the paper's band: 0.1-10 Hz
    f_max_hz: 10.0
    amplitude_nm: 5.0            # sine amplitude (stepped) / peak (multisine); T0: about
                                 # 1.4 deg at the resonance step
    settle_periods: 1.0          # stepped: wait at least this many periods after the ramp-in
    settle_min_s: 8.0            # and at least this long (T0's transient: e^(-0.77 t))
    measure_periods: 4           # whole periods measured (multisine: base periods)
    measure_min_s: 2.0           # measure at least this long (periods rounded up)
    ramp_periods: 2.0            # raised-cosine ramp in and out
    ramp_max_s: 2.0              # a ramp lasts at most this long
    sample_rate_hz: 200.0        # rate of the roll measurement (sim_rig publish_rate_hz)
    publish_rate_hz: 200.0       # rate the moment is published at
    roll_limit_deg: 6.0          # safety: |roll| beyond this aborts the sweep
    abort_ramp_s: 0.5            # ... and the moment ramps to zero over this time
    roll_timeout_s: 0.5          # abort when no roll measurement for this long
    start_timeout_s: 10.0        # abort when no roll measurement arrives after activation
                                 # (or fewer than min_subscribers listen)
    future_stamp_tolerance_s: 0.02  # refuse measurements stamped further ahead of the clock
    min_subscribers: 1           # excite only while the moment has this many matched
                                 # subscribers (the rig): fewer mid-sweep aborts with the ramp
    roll_topic: roll/measured    # the roll estimator's measurement
    roll_type: vector3           # vector3 (Vector3Stamped vector.x) or joint_state
    roll_joint: roll             # joint_state: the joint (sim/truth has 'roll')
    input_source: commanded      # commanded (the published moment, held) or joint_state
                                 # (a measured moment). With sim_rig use joint_state: the
                                 # rig applies a command when it arrives, late in sim time
                                 # and early when it falls behind real time
    input_topic: sim/truth       # joint_state input: topic and joint of a measured moment
    input_joint: roll_actuator   # (effort, N*m)
    input_sampling: hold_before  # hold_before: each value held over the period before its
                                 # stamp (sim_rig); point: samples of a smooth moment
    model_units: si              # si (rad per N*m) or paper (deg per kN*m, like T0)
    reference_model: ''          # e.g. models/paper_t0.yaml, drawn and compared
    output_dir: bags/fvi         # results in <output_dir>/<YYYYmmdd_HHMMSS>/
    autostart: false             # true: configure and activate at start-up
    fit:
      num_order: 1               # zeros
      den_order: 2               # poles
      error: complex             # complex (output error) or log (log-magnitude and phase)
      weighting: uncertainty     # uncertainty (1/u), relative (1/|G|) or none
      sk_iterations: 30
      max_evaluations: 2000
      # The model (model.yaml) is written only from good points and a usable fit; the
      # points, raw series and report are written in any case, the report says why.
      min_coherence: 0.3         # every point at least this coherence (noise alone
                                 # averages 1/measure_periods)
      min_snr_db: 3.0            # and |G| at least this far above its uncertainty (dB;
                                 # the main job's closed-loop 10 Hz line: about 9 dB)
      allow_unstable: false      # true: write an unstable fit anyway
      allow_overparameterised: false  # true: write a fit of more coefficients than the
                                      # points can check (2 N < 1.5 p)
    # For a rig nobody has identified (off by default: the sweep runs as configured above).
    ranging:
      enabled: false             # true: probe first, then size the sweep from the probe
      probe_count: 5             # probe frequencies (stepped) / lines (multisine), log-spaced
      probe_amplitude_nm: 1.0    # probe moment (amplitude / multisine peak): small, the rig
                                 # is unknown; a probe roll beyond roll_limit_deg aborts
      probe_periods: 2           # whole periods each probe line is measured over
      probe_rounds: 3            # rounds at most: a probe too weak to fit runs again at up
                                 # to 10x the moment (its largest line at target_roll_deg),
                                 # one that settled < 3/4 of what its fit asks, settled so
      target_roll_deg: 1.0       # each line (stepped) / the multisine's peak sized for this
      limit_margin: 0.5          # the roll predicted with |G| + 2 u(G) of the probe's fit
                                 # stays within (1 - margin) roll_limit_deg
      max_amplitude_nm: 50.0     # never more moment (roll_actuator clamps at 100 N*m)
      min_snr_db: 40.0           # every line's SNR predicted from the probe's noise: the
                                 # moment is raised (within the limits), then the window
      max_measure_s: 20.0        # lengthened up to this long
      settle_time_constants: 8.0 # settle >= this many 1/(zeta w_n) of the probe fit's least
                                 # damped pole, zeta taken 2 u low, at most halved (0:
                                 # settle_min_s alone)
    # After the first pass: lines around the resonance until it is known (off by default).
    refine:
      enabled: false             # true: extra passes of lines where the fit is least sure
      wn_tolerance_pct: 0.1      # done when 2 u(f_n) <= this % of f_n
      damping_tolerance_pct: 2.0 # and 2 u(zeta) <= this % of zeta
      max_passes: 3              # else at most this many extra passes (the report says so)
      lines_per_pass: 4          # lines added per pass
      span_bandwidths: 3.0       # within this many half-power half-bandwidths (zeta f_n)
