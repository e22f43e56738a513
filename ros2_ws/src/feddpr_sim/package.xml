<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>feddpr_sim</name>
  <version>0.1.0</version>
  <description>UAV-MEC fleet simulator of feddpr: rotary-wing energy model, AoI, no-fly zones; ROS-free vectorized core, Gymnasium environment and the sim node.</description>
  <maintainer email="feddpr-maintainers@example.com">feddpr maintainers</maintainer>
  <license>Apache-2.0</license>

  <depend>rclpy</depend>
  <depend>feddpr_msgs</depend>
  <depend>feddpr_core</depend>
  <depend>std_msgs</depend>
  <depend>geometry_msgs</depend>
  <depend>nav_msgs</depend>
  <depend>visualization_msgs</depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <!-- gymnasium (pip) is needed only for feddpr_sim.gym_env, not by the node -->
  <exec_depend>launch_ros</exec_depend>      <!-- the launch files only -->
  <exec_depend>ros2launch</exec_depend>
  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
