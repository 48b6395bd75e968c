# roll_actuator: the roll actuator (its command input on an IIO DAC channel) and the load cell
# in its rod (an IIO ADC channel), a managed node:
#   roll_actuator --ros-args --params-file roll_actuator.yaml
#   ros2 lifecycle set /roll_actuator configure; ros2 lifecycle set /roll_actuator activate
# (or autostart: true). Calibrations and channels match the simulated rig in devices mode
# (sim_rig.yaml devices: 100 N*m/V for the command and the load cell; DAC output 1, ADC
# input 4). For an identification through the load cell set fvi_sweep's input_source:
# joint_state, input_topic: disturbance/measured, input_joint: roll_actuator.
# autostart, control_rate_hz, dac.*, enable.* and the load cell's device, channel and rate
# need a restart; the rest can change while running.
roll_actuator:
  ros__parameters:
    autostart: false
    control_rate_hz: 200.0             # timeout checked, DAC refreshed (steady clock)
    command_timeout_s: 0.1             # no fresh command this long: zero moment
    future_stamp_tolerance_s: 0.02     # commands stamped further ahead: refused
    max_moment_nm: 100.0               # clamped beyond (the drop step is 41 N*m)
    nm_per_v: 100.0                    # command input: N*m per volt
    zero_offset_v: 0.0                 # the voltage of zero moment
    stop_ramp_s: 0.1                   # deactivate / stop: ramp to zero over this (0: step)
    dac:
      device_dir: '/sys/bus/iio/devices/iio:device0'
      channel: 1
      bits: 16
      signed: false                    # offset binary per out_voltage1_offset
      min_v: -10.0
      max_v: 10.0
    enable:
      path: ''                         # e.g. /sys/class/gpio/gpio17/value; '' = none
      active_low: false
    load_cell:
      enabled: true
      device_dir: '/sys/bus/iio/devices/iio:device0'
      channel: 4
      sample_rate_hz: 200.0            # node clock
      nm_per_v: 100.0
      offset_v: 0.0                    # output at zero moment
      range_nm: 1000.0                 # beyond +/- this: below_range / above_range
      full_scale_v: 10.5
      dropout_timeout_s: 0.2
      recovery_samples: 2
