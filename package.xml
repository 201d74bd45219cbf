<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>lpv_mpc_av</name>
  <version>0.1.0</version>
  <description>
    LPV-MPC trajectory tracking for autonomous vehicles (dynamic bicycle model, OSQP),
    with PSO weight tuning, a plant simulator, reference publishers, linear/LTV/nonlinear MPC
    baselines, MCAP bag recording, replay and offline analysis.
  </description>
  <maintainer email="maintainers@lpv-mpc-av.invalid">lpv_mpc_av maintainers</maintainer>
  <license>Apache-2.0</license>

  <!-- Every key exists in ros/rosdistro (checked at commit 8468e88, 2026-08-22; the key list is
       test/data/rosdistro_keys.txt, test/test_package_manifest.py checks this file against it):
       the ROS packages are released for both Jazzy and Kilted, the others are keys of
       rosdep/python.yaml or rosdep/base.yaml. osqp, daqp, mcap, zstandard and lz4 have no rosdep key:
       `pip install osqp daqp mcap zstandard lz4 commonroad-vehicle-models` (docs/install.md). -->
  <exec_depend>rclpy</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>nav_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>launch</exec_depend>
  <exec_depend>launch_ros</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-numba</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>python3-tqdm</exec_depend>
  <!-- pip keys (rosdep installs them with pip) -->
  <exec_depend>python3-rosbags-pip</exec_depend>
  <exec_depend>mcap-ros2-support</exec_depend>
  <!-- commonroad-vehicle-models (the CommonRoad plants, docs/plants.md) has no rosdep key: pip step -->

  <test_depend>python3-pytest</test_depend>
  <test_depend>python3-pytest-timeout</test_depend>
  <test_depend>python3-pytest-xdist</test_depend>
  <test_depend>python3-colcon-common-extensions</test_depend>
  <!-- ss, for the tests that check every DDS socket is on loopback -->
  <test_depend>iproute2</test_depend>
  <test_depend>python3-hypothesis</test_depend>
  <!-- command_type ackermann / autoware (docs/commands.md): imported only when selected, so not an
       exec_depend; the tests use both. Without a ROS install lpv_mpc_av.tools.build_interfaces
       builds them from interfaces/. -->
  <test_depend>ackermann_msgs</test_depend>
  <test_depend>autoware_control_msgs</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
