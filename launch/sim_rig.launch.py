"""The simulated rig's graph: sim_rig, the two LVDT drivers, the estimator, the controller.

    ros2 launch his_control sim_rig.launch.py mode:=active preset:=aggressive record:=true
    ros2 launch his_control sim_rig.launch.py --show-args

The nodes and their parameters come from the package's graph description
(his_control.orchestration.launch_graph).
"""
from his_control.orchestration.launch_graph import generate


def generate_launch_description():
    return generate('sim')
