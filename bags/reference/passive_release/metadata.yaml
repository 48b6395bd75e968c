rosbag2_bagfile_information:
  version: 9
  storage_identifier: mcap
  duration:
    nanoseconds: 11025000000
  starting_time:
    nanoseconds_since_epoch: 19165000000
  message_count: 12585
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
    message_count: 10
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
    message_count: 2109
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
    message_count: 2102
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
    message_count: 2101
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
    message_count: 2094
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
    message_count: 2087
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
    message_count: 2082
  compression_format: ''
  compression_mode: ''
  relative_file_paths:
  - passive_release_0.mcap
  files:
  - path: passive_release_0.mcap
    starting_time:
      nanoseconds_since_epoch: 19165000000
    duration:
      nanoseconds: 11025000000
    message_count: 12585
  custom_data:
    his_control.version: 0.1.0
    his_control.description: 'Reference bag: passive release drop test of the simulated
      rig (sim_rig, real_time_factor 3, 8 s of rig time after the drop), recorded
      by tools/record_reference_bags.py.'
    his_control.node_parameters: '{"/mcap_recorder": {"all_topics": false, "chunk_interval_s":
      0.5, "chunk_size_kib": 1024, "compression": "zstd", "description": "Reference
      bag: passive release drop test of the simulated rig (sim_rig, real_time_factor
      3, 8 s of rig time after the drop), recorded by tools/record_reference_bags.py.",
      "discovery_period_s": 0.2, "exclude_regex": "", "max_file_duration_s": 0.0,
      "max_file_size_mb": 0.0, "model_files": "", "output": "bags/reference/passive_release",
      "parameter_timeout_s": 10.0, "qos_depth": 5000, "record_node_parameters": true,
      "topic_regex": "", "topics": "sim/truth,actuator/state,his/pressure/p1,his/pressure/p2,lvdt/left/raw,lvdt/right/raw,/diagnostics"},
      "/reference_operator": {"start_type_description_service": true, "use_sim_time":
      false}, "/sim_rig": {"actuator.command_timeout_s": 0.1, "actuator.lead_m_per_rev":
      0.005, "actuator.max_speed_rad_s": 314.0, "actuator.moment_gain_nm_per_m": 1630.0,
      "actuator.speed_time_constant_s": 0.01, "actuator.travel_limit_m": 0.04, "circuit.moment_per_pressure_m3":
      0.0008, "circuit.precharge_pa": 200000.0, "circuit.roll_pressure_pa_per_rad":
      590000.0, "disturbance_timeout_s": 0.5, "drop.hold_s": 1.0, "drop.mode": "release",
      "drop.moment_nm": 0.0, "drop.release_angle_deg": 4.56, "drop.target_peak_deg":
      4.56, "fault_left.mode": "none", "fault_left.spike_probability": 0.02, "fault_left.spike_v":
      2.0, "fault_right.mode": "none", "fault_right.spike_probability": 0.02, "fault_right.spike_v":
      2.0, "lvdt.lever_arm_m": 0.5, "lvdt.noise_std_v": 0.01, "lvdt.offset_v": 0.0,
      "lvdt.rail_v": 10.5, "lvdt.seed": 1, "lvdt.sensitivity_v_per_m": 100.0, "lvdt.stroke_m":
      0.1, "model_file": "models/paper_t0.yaml", "physics_rate_hz": 1000.0, "publish_clock":
      true, "publish_rate_hz": 200.0, "real_time_factor": 3.0, "start_type_description_service":
      true, "use_sim_time": false}}'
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
    his_control.recorded_by: /mcap_recorder
    his_control.started_utc: '2026-12-12T16:39:58+00:00'
    his_control.use_sim_time: 'true'
    his_control.skipped_topics: '{}'
  ros_distro: jazzy
