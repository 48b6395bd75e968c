# sim_rig: the simulated HIS half-car rig. Values marked (interp.) are this project's choice:
# the paper gives none (DESIGN.md section 3). SI units unless the name says otherwise.
sim_rig:
  ros__parameters:
    model_file: models/paper_t0.yaml   # plant, looked up in this config folder
    rig_file: rig.yaml                 # lever arm, lead, moment gain, end stops, motor limit
    plant: transfer_function           # or half_car: the 8-state half-car below (eq. 1-5)
    physics_rate_hz: 1000.0
    publish_rate_hz: 200.0             # LVDT sampling and every other output
    real_time_factor: 1.0              # >1 needs publish_clock: true
    publish_clock: false
    disturbance_timeout_s: 0.5
    lockstep: false                    # sim time: wait for the command of each sample
    lockstep_timeout_s: 0.1            # wall seconds, then step on (counted as a miss)
    future_stamp_tolerance_s: 0.02     # commands/disturbances stamped further ahead: refused
    actuator:                          # (interp.) lead, gain, stops, max speed: rig.yaml
      speed_time_constant_s: 0.01
      command_timeout_s: 0.1
    circuit:                           # (interp.)
      precharge_pa: 200000.0
      roll_pressure_pa_per_rad: 590000.0
      moment_per_pressure_m3: 0.0008
    lvdt:
      sensitivity_v_per_m: 100.0       # +/-10 V over +/-0.1 m
      offset_v: 0.0
      stroke_m: 0.1
      rail_v: 10.5
      noise_std_v: 0.01                # 0.1 mm rms per sensor
      seed: 1
    fault_left:
      mode: none                       # none, nan, inf, stuck, spike, dropout, out_of_stroke
      spike_v: 2.0
      spike_probability: 0.02
    fault_right:
      mode: none
      spike_v: 2.0
      spike_probability: 0.02
    drop:
      mode: step                       # step (sudden roll moment) or release (from an angle)
      target_peak_deg: 4.56            # the paper's passive drop-test peak
      moment_nm: 0.0                   # 0: sized from target_peak_deg
      release_angle_deg: 4.56
      hold_s: 1.0                      # release: held at the angle this long, then let go
    devices:                           # the devices beneath the hardware drivers (off: topics)
      enabled: false                   # true: CAN drive + IIO folder, no sensor/actuator topics
      iio_dir: ''                      # e.g. /tmp/his_rig: drivers read <iio_dir>/iio:device0
      can_host: 127.0.0.1              # CAN hub (socketcand protocol), loopback only
      can_port: 0                      # 0: a free port (on /diagnostics as can_port)
      can_channel: can0
      start_hub: true                  # false: join a hub that is already running
      node_id: 1                       # the simulated CiA 402 drive (motor_drive.yaml canopen)
      counts_per_rev: 4096.0           # encoder counts per motor revolution (motor_drive.yaml)
      velocity_units_per_rad_s: 0.0    # 0: counts/s (motor_drive.yaml)
      pressure_pa_per_v: 100000.0      # 0-10 V for 0-1 MPa
      load_cell_nm_per_v: 100.0
      roll_actuator_nm_per_v: 100.0
    device_faults:                     # live: faults of the simulated devices (devices on)
      drive: none                      # none, mute, heartbeat_stop, pdo_stop or fault
      drive_error_code: 8976           # fault: its EMCY code (0x2310, over-current)
    half_car:                          # (interp.) plant: half_car; roll mode 2.115 Hz, 952 N*m/rad
      half_track_m: 0.5
      sprung_mass_kg: 40.0
      roll_inertia_kg_m2: 5.39
      unsprung_mass_kg: 6.0
      tyre_stiffness_n_per_m: 50000.0
      tyre_damping_n_s_per_m: 50.0
      spring_stiffness_n_per_m: 1400.0
      damper_n_s_per_m: 8.0
      his_roll_stiffness_nm_per_rad: 290.0
      his_roll_damping_nm_s_per_rad: 5.0
