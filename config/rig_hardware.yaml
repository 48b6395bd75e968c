# The hardware rig: what his_experiment --rig hardware gives the nodes it starts, after each
# node's own file (lvdt_driver.yaml, motor_drive.yaml, ...) and before the operator's
# --params-file (this rig's device paths and calibrations, which win). Node-keyed.
lvdt_left:
  ros__parameters:
    backend: iio                 # the LVDT conditioners on the IIO ADC (lvdt_driver.yaml iio.*)
lvdt_right:
  ros__parameters:
    backend: iio
