<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <!-- The autoware_control_msgs interface package (autowarefoundation/autoware_msgs, 1.12.0),
       with its published field lists, for machines where Autoware's package is not installed.
       Built by lpv_mpc_av/tools/build_interfaces.py; see docs/commands.md. -->
  <name>autoware_control_msgs</name>
  <version>1.12.0</version>
  <description>Autoware control commands (field-compatible with autowarefoundation/autoware_msgs).</description>
  <maintainer email="maintainers@lpv-mpc-av.invalid">lpv_mpc_av maintainers</maintainer>
  <license>Apache License 2.0</license>

  <buildtool_depend>ament_cmake</buildtool_depend>
  <buildtool_depend>rosidl_default_generators</buildtool_depend>
  <depend>builtin_interfaces</depend>
  <exec_depend>rosidl_default_runtime</exec_depend>
  <member_of_group>rosidl_interface_packages</member_of_group>

  <export>
    <build_type>ament_cmake</build_type>
  </export>
</package>
