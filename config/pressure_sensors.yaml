# pressure_sensors: the HIS circuit pressure transducers P1 and P2 on a Linux IIO ADC.
#   pressure_sensors --ros-args --params-file pressure_sensors.yaml
# Calibration and channels match the simulated rig in devices mode (sim_rig.yaml devices:
# 1e5 Pa/V, i.e. 0-10 V for 0-1 MPa; P1 on channel 2, P2 on channel 3; 0.2 MPa precharge);
# on the real rig put each transducer's own calibration here. SI units (Pa, V, s).
# sample_rate_hz, iio.* and the channels need a restart; the rest can change while running.
pressure_sensors:
  ros__parameters:
    sample_rate_hz: 200.0              # both channels read at this rate (node clock)
    min_pa: -10000.0                   # below: below_range (the transducer reads from 0 Pa)
    max_pa: 1000000.0                  # above: above_range (its full scale, 1 MPa)
    full_scale_v: 10.5                 # ADC range +/-: beyond is out of range
    stuck_time_s: 2.0                  # no change above stuck_tolerance_pa this long: stuck
    stuck_tolerance_pa: 10.0           # below one ADC code (31 Pa at 1e5 Pa/V)
    spike_threshold_pa: 50000.0        # > 8 x the fastest circuit change per sample
    dropout_timeout_s: 0.2             # no reading this long: dropout
    recovery_samples: 5                # sane readings withheld after a fault
    noise_std_pa: 1000.0               # published variance = this squared
    iio:
      device_dir: '/sys/bus/iio/devices/iio:device0'
    p1:
      channel: 2
      pa_per_v: 100000.0
      offset_v: 0.0                    # output at 0 Pa
    p2:
      channel: 3
      pa_per_v: 100000.0
      offset_v: 0.0
