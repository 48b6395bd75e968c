"""The hardware rig's graph: the LVDT drivers on the IIO ADC, motor_drive (CANopen),
pressure_sensors, roll_actuator, the estimator and the controller.

    ros2 launch his_control hardware_rig.launch.py params_file:=/etc/his/rig1.yaml
    ros2 launch his_control hardware_rig.launch.py enable_drive:=true mode:=active

motor_drive and roll_actuator are configured but left disabled unless enable_drive:=true
(``ros2 lifecycle set /motor_drive activate`` enables the drive). The nodes and their
parameters come from the package's graph description (his_control.orchestration.launch_graph).
"""
from his_control.orchestration.launch_graph import generate


def generate_launch_description():
    return generate('hardware')
