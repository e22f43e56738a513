<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>feddpr_bridge</name>
  <version>0.1.0</version>
  <description>Bridge from feddpr policies to real UAV stacks (MAVROS, ArduPilot DDS, Aerostack2, PX4 uXRCE-DDS): frames, a safety layer, a vehicle emulator; ROS-free core and thin nodes.</description>
  <maintainer email="feddpr-maintainers@example.com">feddpr maintainers</maintainer>
  <license>Apache-2.0</license>

  <depend>rclpy</depend>
  <depend>feddpr_msgs</depend>
  <depend>feddpr_core</depend>
  <depend>feddpr_sim</depend>
  <depend>feddpr_agents</depend>              <!-- pilot_node: the policy -->
  <depend>feddpr_server</depend>              <!-- pilot_node: the model file -->
  <depend>std_msgs</depend>
  <depend>std_srvs</depend>
  <depend>geometry_msgs</depend>
  <depend>nav_msgs</depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-torch</exec_depend>
  <!-- px4_msgs is needed only for stack:=px4; it is imported where it is installed -->
  <exec_depend>launch_ros</exec_depend>      <!-- the launch files only -->
  <exec_depend>ros2launch</exec_depend>
  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
