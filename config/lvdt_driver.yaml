# lvdt_driver: one node per LVDT, run as
#   lvdt_driver --ros-args -r __node:=lvdt_left -p side:=left --params-file lvdt_driver.yaml
# (and the same for right). Calibration and range match the simulated rig (sim_rig.yaml lvdt:
# 100 V/m, offset 0 V, stroke 0.1 m, 200 Hz, noise 0.01 V = 0.1 mm rms); on the real rig put
# each sensor's own calibration here. SI units unless the name says otherwise.
# Only calibration and checks can change while running; side, backend, sample_rate_hz, iio.*
# and serial.* need a restart.
lvdt_left:
  ros__parameters:
    side: left
    rate_check:                       # samples published per second (sample_rate_hz): WARN outside [min (1 - tol), max (1 + tol)]
      min_hz: 200.0                    # the LVDT sample rate
      max_hz: 200.0
      tolerance: 0.1
      window: 5                        # status periods (s) the rate is taken over
    backend: topic                     # topic (lvdt/left/raw), iio or serial
    sample_rate_hz: 200.0              # nominal; iio is polled at it
    stroke_m: 0.1                      # beyond +/- this: out_of_stroke
    stuck_time_s: 0.5                  # no change above stuck_tolerance_m this long: stuck
    stuck_tolerance_m: 1.0e-5          # 1 mV at 100 V/m: a tenth of the noise
    dropout_timeout_s: 0.2             # 40 sample periods without a reading: dropout
    spike_threshold_m: 0.01            # > 0.5 m x 1 rad/s / 200 Hz + 6 sqrt(2) x 0.1 mm
    recovery_samples: 5                # sane readings withheld after a fault
    future_stamp_tolerance_s: 0.02     # raw samples stamped further ahead: refused
    zero_samples: 100                  # ~/zero averages the last 100 sane readings (0.5 s)
    zero_max_spread_m: 0.001           # ... and refuses if they spread more (not at rest)
    calibration:
      model: linear                    # linear or polynomial
      gain_m_per_v: 0.01               # 1 / (100 V/m)
      offset_v: 0.0
      polynomial_v_to_m: [0.01, 0.0]   # model polynomial: z = c0 v^n + ... + cn
      full_scale_v: 10.5               # ADC range (the sim's rail)
    iio:
      device_dir: '/sys/bus/iio/devices/iio:device0'
      channel: 0
    serial:
      port: /dev/ttyUSB0
      baud_rate: 115200
      line_format: volts               # volts: '<V>' per line; time_volts: '<t s>,<V>'
lvdt_right:
  ros__parameters:
    side: right
    rate_check:                       # samples published per second (sample_rate_hz): WARN outside [min (1 - tol), max (1 + tol)]
      min_hz: 200.0                    # the LVDT sample rate
      max_hz: 200.0
      tolerance: 0.1
      window: 5                        # status periods (s) the rate is taken over
    backend: topic
    sample_rate_hz: 200.0
    stroke_m: 0.1
    stuck_time_s: 0.5
    stuck_tolerance_m: 1.0e-5
    dropout_timeout_s: 0.2
    spike_threshold_m: 0.01
    recovery_samples: 5
    future_stamp_tolerance_s: 0.02
    zero_samples: 100
    zero_max_spread_m: 0.001
    calibration:
      model: linear
      gain_m_per_v: 0.01
      offset_v: 0.0
      polynomial_v_to_m: [0.01, 0.0]
      full_scale_v: 10.5
    iio:
      device_dir: '/sys/bus/iio/devices/iio:device0'
      channel: 1
    serial:
      port: /dev/ttyUSB1
      baud_rate: 115200
      line_format: volts
