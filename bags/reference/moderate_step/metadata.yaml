rosbag2_bagfile_information:
  version: 9
  storage_identifier: mcap
  duration:
    nanoseconds: 10840000000
  starting_time:
    nanoseconds_since_epoch: 13735000000
  message_count: 24130
  topics_with_message_count:
  - topic_metadata:
      name: /diagnostics
      type: diagnostic_msgs/msg/DiagnosticArray
      serialization_format: cdr
      offered_qos_profiles:
      - history: unknown
        depth: 0
        reliability: reliable
        durability: volatile
        deadline:
          sec: 9223372036
          nsec: 854775807
        lifespan:
          sec: 9223372036
          nsec: 854775807
        liveliness: automatic
        liveliness_lease_duration:
          sec: 9223372036
          nsec: 854775807
        avoid_ros_namespace_conventions: false
      type_description_hash: RIHS01_5a8a36efb05fb25070fa0fb3810290c0e6cd4862b54a8fb975a1ee8dc55a333e
    message_count: 293
  - topic_metadata:
      name: /parameter_events
      type: rcl_interfaces/msg/ParameterEvent
      serialization_format: cdr
      offered_qos_profiles:
      - history: unknown
        depth: 0
        reliability: reliable
        durability: volatile
        deadline:
          sec: 9223372036
          nsec: 854775807
        lifespan:
          sec: 9223372036
          nsec: 854775807
        liveliness: automatic
        liveliness_lease_duration:
          sec: 9223372036
          nsec: 854775807
        avoid_ros_namespace_conventions: false
      type_description_hash: RIHS01_043e627780fcad87a22d225bc2a037361dba713fca6a6b9f4b869a5aa0393204
    message_count: 1
  - topic_metadata:
      name: /lvdt/left/displacement
      type: geometry_msgs/msg/PointStamped
      serialization_format: cdr
      offered_qos_profiles:
      - history: unknown
        depth: 0
        reliability: best_effort
        durability: volatile
        deadline:
          sec: 9223372036
          nsec: 854775807
        lifespan:
          sec: 9223372036
          nsec: 854775807
        liveliness: automatic
        liveliness_lease_duration:
          sec: 9223372036
          nsec: 854775807
        avoid_ros_namespace_conventions: false
      type_description_hash: RIHS01_4c0296af86e01e562e9e0405d138a01537247580076c58ea38d7923ac1045897
    message_count: 2165
  - topic_metadata:
      name: /lvdt/right/displacement
      type: geometry_msgs/msg/PointStamped
      serialization_format: cdr
      offered_qos_profiles:
      - history: unknown
        depth: 0
        reliability: best_effort
        durability: volatile
        deadline:
          sec: 9223372036
          nsec: 854775807
        lifespan:
          sec: 9223372036
          nsec: 854775807
        liveliness: automatic
        liveliness_lease_duration:
          sec: 9223372036
          nsec: 854775807
        avoid_ros_namespace_conventions: false
      type_description_hash: RIHS01_4c0296af86e01e562e9e0405d138a01537247580076c58ea38d7923ac1045897
    message_count: 2165
  - topic_metadata:
      name: /actuator/speed_cmd
      type: sensor_msgs/msg/JointState
      serialization_format: cdr
      offered_qos_profiles:
      - history: unknown
        depth: 0
        reliability: reliable
        durability: volatile
        deadline:
          sec: 9223372036
          nsec: 854775807
        lifespan:
          sec: 9223372036
          nsec: 854775807
        liveliness: automatic
        liveliness_lease_duration:
          sec: 9223372036
          nsec: 854775807
        avoid_ros_namespace_conventions: false
      type_description_hash: RIHS01_a13ee3a330e346c9d87b5aa18d24e11690752bd33a0350f11c5882bc9179260e
    message_count: 2164
  - topic_metadata:
      name: /actuator/state
      type: sensor_msgs/msg/JointState
      serialization_format: cdr
      offered_qos_profiles:
      - history: unknown
        depth: 0
        reliability: reliable
        durability: volatile
        deadline:
          sec: 9223372036
          nsec: 854775807
        lifespan:
          sec: 9223372036
          nsec: 854775807
        liveliness: automatic
        liveliness_lease_duration:
          sec: 9223372036
          nsec: 854775807
        avoid_ros_namespace_conventions: false
      type_description_hash: RIHS01_a13ee3a330e346c9d87b5aa18d24e11690752bd33a0350f11c5882bc9179260e
    message_count: 2169
  - topic_metadata:
      name: /his/pressure/p1
      type: sensor_msgs/msg/FluidPressure
      serialization_format: cdr
      offered_qos_profiles:
      - history: unknown
        depth: 0
        reliability: reliable
        durability: volatile
        deadline:
          sec: 9223372036
          nsec: 854775807
        lifespan:
          sec: 9223372036
          nsec: 854775807
        liveliness: automatic
        liveliness_lease_duration:
          sec: 9223372036
          nsec: 854775807
        avoid_ros_namespace_conventions: false
      type_description_hash: RIHS01_22dfb2b145a0bd5a31a1ac3882a1b32148b51d9b2f3bab250290d66f3595bc32
    message_count: 2169
  - topic_metadata:
      name: /his/pressure/p2
      type: sensor_msgs/msg/FluidPressure
      serialization_format: cdr
      offered_qos_profiles:
      - history: unknown
        depth: 0
        reliability: reliable
        durability: volatile
        deadline:
          sec: 9223372036
          nsec: 854775807
        lifespan:
          sec: 9223372036
          nsec: 854775807
        liveliness: automatic
        liveliness_lease_duration:
          sec: 9223372036
          nsec: 854775807
        avoid_ros_namespace_conventions: false
      type_description_hash: RIHS01_22dfb2b145a0bd5a31a1ac3882a1b32148b51d9b2f3bab250290d66f3595bc32
    message_count: 2169
  - topic_metadata:
      name: /lvdt/left/raw
      type: geometry_msgs/msg/Vector3Stamped
      serialization_format: cdr
      offered_qos_profiles:
      - history: unknown
        depth: 0
        reliability: best_effort
        durability: volatile
        deadline:
          sec: 9223372036
          nsec: 854775807
        lifespan:
          sec: 9223372036
          nsec: 854775807
        liveliness: automatic
        liveliness_lease_duration:
          sec: 9223372036
          nsec: 854775807
        avoid_ros_namespace_conventions: false
      type_description_hash: RIHS01_d4829622288cbb443886e7ea94ea5671a3b1be6bab4ad04224432a65f7d7887a
    message_count: 2169
  - topic_metadata:
      name: /lvdt/right/raw
      type: geometry_msgs/msg/Vector3Stamped
      serialization_format: cdr
      offered_qos_profiles:
      - history: unknown
        depth: 0
        reliability: best_effort
        durability: volatile
        deadline:
          sec: 9223372036
          nsec: 854775807
        lifespan:
          sec: 9223372036
          nsec: 854775807
        liveliness: automatic
        liveliness_lease_duration:
          sec: 9223372036
          nsec: 854775807
        avoid_ros_namespace_conventions: false
      type_description_hash: RIHS01_d4829622288cbb443886e7ea94ea5671a3b1be6bab4ad04224432a65f7d7887a
    message_count: 2169
  - topic_metadata:
      name: /roll/estimate
      type: sensor_msgs/msg/JointState
      serialization_format: cdr
      offered_qos_profiles:
      - history: unknown
        depth: 0
        reliability: reliable
        durability: volatile
        deadline:
          sec: 9223372036
          nsec: 854775807
        lifespan:
          sec: 9223372036
          nsec: 854775807
        liveliness: automatic
        liveliness_lease_duration:
          sec: 9223372036
          nsec: 854775807
        avoid_ros_namespace_conventions: false
      type_description_hash: RIHS01_a13ee3a330e346c9d87b5aa18d24e11690752bd33a0350f11c5882bc9179260e
    message_count: 2164
  - topic_metadata:
      name: /roll/measured
      type: geometry_msgs/msg/Vector3Stamped
      serialization_format: cdr
      offered_qos_profiles:
      - history: unknown
        depth: 0
        reliability: reliable
        durability: volatile
        deadline:
          sec: 9223372036
          nsec: 854775807
        lifespan:
          sec: 9223372036
          nsec: 854775807
        liveliness: automatic
        liveliness_lease_duration:
          sec: 9223372036
          nsec: 854775807
        avoid_ros_namespace_conventions: false
      type_description_hash: RIHS01_d4829622288cbb443886e7ea94ea5671a3b1be6bab4ad04224432a65f7d7887a
    message_count: 2164
  - topic_metadata:
      name: /sim/truth
      type: sensor_msgs/msg/JointState
      serialization_format: cdr
      offered_qos_profiles:
      - history: unknown
        depth: 0
        reliability: reliable
        durability: volatile
        deadline:
          sec: 9223372036
          nsec: 854775807
        lifespan:
          sec: 9223372036
          nsec: 854775807
        liveliness: automatic
        liveliness_lease_duration:
          sec: 9223372036
          nsec: 854775807
        avoid_ros_namespace_conventions: false
      type_description_hash: RIHS01_a13ee3a330e346c9d87b5aa18d24e11690752bd33a0350f11c5882bc9179260e
    message_count: 2169
  compression_format: ''
  compression_mode: ''
  relative_file_paths:
  - moderate_step_0.mcap
  files:
  - path: moderate_step_0.mcap
    starting_time:
      nanoseconds_since_epoch: 13735000000
    duration:
      nanoseconds: 10840000000
    message_count: 24130
  custom_data:
    his_control.version: 0.1.0
    his_control.description: 'his_experiment 0.1.0, sim rig: stage drop_step_moderate
      (drop step moderate)'
    his_control.node_parameters: '{"/his_experiment": {"start_type_description_service":
      true, "use_sim_time": false}, "/lqr_controller": {"actuator_timeout_s": 0.1,
      "autostart": true, "brake_distance_m": 0.005, "design.design_units": "paper",
      "design.lead_m_per_rev": 0.005, "design.moment_gain_nm_per_m": 1630.0, "design.preset":
      "moderate", "design.q_diag": [], "design.r": 1.0, "estimate_max_age_s": 0.05,
      "estimate_timeout_s": 0.05, "executor": "single", "future_stamp_tolerance_s":
      0.02, "integral_limit_rad_s": 0.5, "max_speed_rad_s": 314.0, "mode": "passive",
      "model_file": "models/paper_t0.yaml", "publish_command_source": false, "rig_file":
      "rig.yaml", "start_type_description_service": true, "travel_limit_m": 0.035,
      "use_sim_time": true}, "/lvdt_left": {"backend": "topic", "calibration.full_scale_v":
      10.5, "calibration.gain_m_per_v": 0.01, "calibration.model": "linear", "calibration.offset_v":
      0.0, "calibration.polynomial_v_to_m": [0.01, 0.0], "dropout_timeout_s": 0.2,
      "executor": "single", "future_stamp_tolerance_s": 0.02, "iio.channel": 0, "iio.device_dir":
      "/sys/bus/iio/devices/iio:device0", "recovery_samples": 5, "sample_rate_hz":
      200.0, "serial.baud_rate": 115200, "serial.line_format": "volts", "serial.port":
      "/dev/ttyUSB0", "side": "left", "spike_threshold_m": 0.01, "start_type_description_service":
      true, "stroke_m": 0.1, "stuck_time_s": 0.5, "stuck_tolerance_m": 1e-05, "use_sim_time":
      true, "zero_max_spread_m": 0.001, "zero_samples": 100}, "/lvdt_right": {"backend":
      "topic", "calibration.full_scale_v": 10.5, "calibration.gain_m_per_v": 0.01,
      "calibration.model": "linear", "calibration.offset_v": 0.0, "calibration.polynomial_v_to_m":
      [0.01, 0.0], "dropout_timeout_s": 0.2, "executor": "single", "future_stamp_tolerance_s":
      0.02, "iio.channel": 1, "iio.device_dir": "/sys/bus/iio/devices/iio:device0",
      "recovery_samples": 5, "sample_rate_hz": 200.0, "serial.baud_rate": 115200,
      "serial.line_format": "volts", "serial.port": "/dev/ttyUSB1", "side": "right",
      "spike_threshold_m": 0.01, "start_type_description_service": true, "stroke_m":
      0.1, "stuck_time_s": 0.5, "stuck_tolerance_m": 1e-05, "use_sim_time": true,
      "zero_max_spread_m": 0.001, "zero_samples": 100}, "/mcap_recorder_02": {"all_topics":
      false, "chunk_interval_s": 1.0, "chunk_size_kib": 1024, "compression": "zstd",
      "description": "his_experiment 0.1.0, sim rig: stage drop_step_moderate (drop
      step moderate)", "discovery_period_s": 1.0, "exclude_regex": "", "max_file_duration_s":
      0.0, "max_file_size_mb": 0.0, "model_files": "", "output": "/tmp/reference_bags_1s4hsk80/run/bags/moderate_step",
      "parameter_timeout_s": 10.0, "qos_depth": 1000, "record_node_parameters": true,
      "topic_regex": "", "topics": "sim/truth,actuator/state,actuator/speed_cmd,his/pressure/p1,his/pressure/p2,lvdt/left/raw,lvdt/right/raw,lvdt/left/displacement,lvdt/right/displacement,roll/measured,roll/estimate,disturbance/roll_moment,fvi/progress,/diagnostics,/parameter_events"},
      "/roll_estimator": {"disturbance_random_walk_nm_per_sqrt_s": 10.0, "estimate_disturbance":
      true, "executor": "single", "future_stamp_tolerance_s": 0.02, "gate_sigma":
      5.0, "initial_disturbance_sigma_nm": 100.0, "initial_rate_sigma_rad_s": 1.0,
      "initial_roll_sigma_rad": 0.1, "invalid_timeout_s": 0.5, "jump_confirm_s": 0.025,
      "jump_outlier_sigma": 3.0, "jump_sigma": 5.0, "jump_window_s": 0.05, "lead_m_per_rev":
      0.005, "lever_arm_m": 0.5, "max_extrapolation_s": 0.05, "measurement_noise_rad":
      0.000141421356, "measurement_timeout_s": 0.05, "model_file": "models/paper_t0.yaml",
      "moment_gain_nm_per_m": 1630.0, "outlier_timeout_s": 0.05, "pair_tolerance_s":
      0.001, "piston_range_m": 0.1, "piston_speed_source": "state", "predict_rate_hz":
      100.0, "process_noise_nm_sqrt_s": 0.2, "rig_file": "rig.yaml", "start_type_description_service":
      true, "use_sim_time": true, "warmup_updates": 10}, "/sim_rig": {"actuator.command_timeout_s":
      0.1, "actuator.lead_m_per_rev": 0.005, "actuator.max_speed_rad_s": 314.0, "actuator.moment_gain_nm_per_m":
      1630.0, "actuator.speed_time_constant_s": 0.01, "actuator.travel_limit_m": 0.04,
      "circuit.moment_per_pressure_m3": 0.0008, "circuit.precharge_pa": 200000.0,
      "circuit.roll_pressure_pa_per_rad": 590000.0, "device_faults.drive": "none",
      "device_faults.drive_error_code": 8976, "devices.can_channel": "can0", "devices.can_host":
      "127.0.0.1", "devices.can_port": 0, "devices.counts_per_rev": 4096.0, "devices.enabled":
      false, "devices.iio_dir": "", "devices.load_cell_nm_per_v": 100.0, "devices.node_id":
      1, "devices.pressure_pa_per_v": 100000.0, "devices.roll_actuator_nm_per_v":
      100.0, "devices.start_hub": true, "devices.velocity_units_per_rad_s": 0.0, "disturbance_timeout_s":
      0.5, "drop.hold_s": 1.0, "drop.mode": "step", "drop.moment_nm": 0.0, "drop.release_angle_deg":
      4.56, "drop.target_peak_deg": 4.56, "executor": "single", "fault_left.mode":
      "none", "fault_left.spike_probability": 0.02, "fault_left.spike_v": 2.0, "fault_right.mode":
      "none", "fault_right.spike_probability": 0.02, "fault_right.spike_v": 2.0, "future_stamp_tolerance_s":
      0.02, "half_car.damper_n_s_per_m": 8.0, "half_car.half_track_m": 0.5, "half_car.his_roll_damping_nm_s_per_rad":
      5.0, "half_car.his_roll_stiffness_nm_per_rad": 290.0, "half_car.roll_inertia_kg_m2":
      5.39, "half_car.spring_stiffness_n_per_m": 1400.0, "half_car.sprung_mass_kg":
      40.0, "half_car.tyre_damping_n_s_per_m": 50.0, "half_car.tyre_stiffness_n_per_m":
      50000.0, "half_car.unsprung_mass_kg": 6.0, "lockstep": true, "lockstep_timeout_s":
      2.0, "lvdt.lever_arm_m": 0.5, "lvdt.noise_std_v": 0.01, "lvdt.offset_v": 0.0,
      "lvdt.rail_v": 10.5, "lvdt.seed": 1, "lvdt.sensitivity_v_per_m": 100.0, "lvdt.stroke_m":
      0.1, "model_file": "models/paper_t0.yaml", "physics_rate_hz": 1000.0, "plant":
      "transfer_function", "publish_clock": true, "publish_rate_hz": 200.0, "real_time_factor":
      2.0, "rig_file": "rig.yaml", "start_type_description_service": true, "use_sim_time":
      false}}'
    his_control.model.models/paper_t0.yaml: '# The paper''s identified open loop (eq.
      6): roll-actuator moment -> roll angle.

      # Interpretation (DESIGN.md section 1): angle in degrees per moment in kN*m,
      which gives a bench

      # rig of about 5.4 kg*m^2 roll inertia and 950 N*m/rad roll stiffness. Topics
      carry SI units;

      # the loader converts (rad per N*m).

      description: Paper T0, identified open loop by FVI (eq. 6)

      num: [-97.64, 10630.0]

      den: [1.0, 1.547, 176.7]

      input_unit: kN*m

      output_unit: deg

      '
    his_control.recorded_by: /mcap_recorder_02
    his_control.started_utc: '2026-12-21T10:30:58+00:00'
    his_control.use_sim_time: 'true'
    his_control.skipped_topics: '{}'
  ros_distro: jazzy
