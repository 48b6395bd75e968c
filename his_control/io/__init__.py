"""The hardware I/O layer: device interfaces beside the core, pure where they can be.

Readers for the rig's devices (:mod:`.iio`: a Linux IIO ADC through sysfs, :mod:`.serial_daq`:
a serial DAQ's text lines). They may use the core; the core never imports them, and nothing
here imports rclpy: the nodes in :mod:`his_control.ros` wrap them.

The motor drive interface is :mod:`.drive` (``MotorDrive``); :mod:`.canopen_drive` implements
it for a CiA 402 drive in profile velocity mode over CANopen (python-canopen on a python-can
bus), with the profile's objects and state machine in :mod:`.cia402`.
"""
