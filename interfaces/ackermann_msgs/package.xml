<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <!-- The ackermann_msgs interface package (ros-drivers/ackermann_msgs, ROS 2 branch, 2.0.2), with
       its published field lists, for machines where the ROS distribution's package is not
       installed. Built by lpv_mpc_av/tools/build_interfaces.py; see docs/commands.md. -->
  <name>ackermann_msgs</name>
  <version>2.0.2</version>
  <description>Drive commands for Ackermann-steered vehicles (field-compatible with ros-drivers/ackermann_msgs).</description>
  <maintainer email="maintainers@lpv-mpc-av.invalid">lpv_mpc_av maintainers</maintainer>
  <license>BSD</license>

  <buildtool_depend>ament_cmake</buildtool_depend>
  <buildtool_depend>rosidl_default_generators</buildtool_depend>
  <depend>std_msgs</depend>
  <exec_depend>rosidl_default_runtime</exec_depend>
  <member_of_group>rosidl_interface_packages</member_of_group>

  <export>
    <build_type>ament_cmake</build_type>
  </export>
</package>
