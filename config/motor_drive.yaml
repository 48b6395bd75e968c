# motor_drive: the HIS actuator's motor drive on the real rig (a managed node). It applies
# actuator/speed_cmd to the drive and publishes actuator/state from the drive's feedback.
# SI units. Lead, travel limit and speed limit come from the rig file (config/rig.yaml)
# unless set here. The drive is enabled only on activate (or autostart: true).
motor_drive:
  ros__parameters:
    backend: canopen                 # canopen (CiA 402 over CANopen) or analog (+-10 V DAC)
    autostart: false                 # true: configure + activate at start
    rig_file: rig.yaml               # lead_m_per_rev, travel_limit_m, max_speed_rad_s
    control_rate_hz: 200.0           # poll the drive and send the speed at this rate
    command_timeout_s: 0.1           # no fresh speed command for this long: speed 0
    future_stamp_tolerance_s: 0.02   # commands stamped further ahead of the clock: refused
    brake_distance_m: 0.005          # speed towards an end stop falls to 0 over this
    centre_motor_rad: 0.0            # motor angle with the piston centred (the drive's zero)
    enable_timeout_s: 1.0            # activate fails if the drive is not enabled within this
    fault_reset_timeout_s: 1.0       # ~/fault_reset fails if the drive stays in fault
    canopen:
      eds_path: drives/cia402_velocity.eds   # relative: the package config folder
      node_id: 1
      interface: socketcan           # python-can: socketcan on the rig (socketcand, virtual
      channel: can0                  #   for the simulated drive)
      bitrate: 500000
      host: 127.0.0.1                # socketcand only
      port: 29536                    # socketcand only
      counts_per_rev: 4096.0         # position counts per motor revolution
      velocity_units_per_rad_s: 0.0  # 0: counts per second (a drive in 0.1 rpm: 95.49)
      current_a_per_unit: 0.0        # 0: per mille of the rated current (0x6075)
      torque_nm_per_unit: 0.0        # 0: per mille of the rated torque (0x6076)
      heartbeat_period_ms: 100       # the drive's producer heartbeat (0x1017)
      heartbeat_timeout_s: 0.5       # no heartbeat for this long: fault, motor stopped
      host_node_id: 127              # the host's own heartbeat (0x77F), which the drive
                                     #   watches; not the drive's node_id
      host_heartbeat_period_ms: 100  # the host sends it this often
      host_heartbeat_timeout_ms: 300 # none for this long: the drive quick-stops the motor by
                                     #   itself (host killed, bus cut); > 2 x the period;
                                     #   0: the drive does not watch the host (unsafe)
      tpdo_period_ms: 10             # feedback PDO event timer
      pdo_timeout_s: 0.1             # no feedback PDO for this long: fault, motor stopped
      sdo_timeout_s: 0.3
      vendor_id: -1                  # -1: any drive; else configure refuses another
      product_code: -1
    # With backend: analog, the +-10 V drive's wiring (see his_control/io/analog_drive.py):
    # analog:
    #   dac_device_dir: /sys/bus/iio/devices/iio:device1   # the command DAC
    #   dac_channel: 0
    #   dac_bits: 16
    #   dac_signed: false
    #   rpm_per_volt: 300.0          # drive gain (or volts_per_rad_s, the other 0)
    #   zero_trim_v: 0.0
    #   command_limit_v: 10.0
    #   feedback: counter            # counter (encoder) or lvdt (the piston's LVDT)
    #   counter_path: /sys/bus/counter/devices/counter0/count0/count
    #   counts_per_rev: 4096.0
    #   enable: gpio                 # gpio (a 0/1 file) or dac (a DAC channel)
    #   enable_path: /sys/class/gpio/gpio17/value
    #   fault_path: ''               # a fault or drive-ready input (empty: none)
    #   fault_active_low: false
