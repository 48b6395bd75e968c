<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>his_control</name>
  <version>0.1.0</version>
  <description>
    Nodes for a half-car test rig with an active hydraulically interconnected suspension (HIS):
    simulated rig, LVDT drivers, Kalman roll estimator, LQR controller, forced-vibration
    identification and MCAP recording.
  </description>
  <maintainer email="maintainers@users.noreply.hiscontrol.example">his_control maintainers</maintainer>
  <license>Apache-2.0</license>

  <!-- Every key below is a ROS 2 Jazzy package or a rosdep key of ros/rosdistro
       rosdep/python.yaml; test/unit/test_package_xml.py checks them against the package's
       imports. doc/ros_package.md, "Dependencies and rosdep", has the table. -->

  <buildtool_depend>python3-setuptools</buildtool_depend>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>launch</exec_depend>
  <exec_depend>launch_ros</exec_depend>
  <exec_depend>lifecycle_msgs</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>ros2launch</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>python3-can</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-serial</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <!-- Run-time dependencies with no system-package rosdep key: not declared above (a pip
       rule cannot be released on the ROS build farm, and rosdep's pip installs land outside
       any venv). Install them from PyPI with the versions pinned in requirements.txt.
       pip-only: canopen filterpy foxglove-sdk mcap mcap-ros2-support zstandard -->

  <test_depend>python3-pytest</test_depend>
  <test_depend>python3-flake8</test_depend>
  <test_depend>python3-mypy</test_depend>
  <test_depend>python3-catkin-pkg-modules</test_depend>
  <test_depend>python3-colcon-common-extensions</test_depend>
  <test_depend>ros2cli</test_depend>
  <test_depend>ros2lifecycle</test_depend>
  <test_depend>ros2param</test_depend>
  <test_depend>ros2pkg</test_depend>
  <test_depend>ros2run</test_depend>
  <test_depend>ros2service</test_depend>
  <test_depend>ros2topic</test_depend>
  <!-- Test-only dependencies from PyPI (requirements.txt), no system-package rosdep key:
       pip-only-test: control rosbags -->

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
