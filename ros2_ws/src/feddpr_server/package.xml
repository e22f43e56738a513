<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>feddpr_server</name>
  <version>0.1.0</version>
  <description>Federated server of feddpr: weighted FedAvg, mu_global annealing, round state machine, checkpoints and the server node; also the in-process trainer.</description>
  <maintainer email="feddpr-maintainers@example.com">feddpr maintainers</maintainer>
  <license>Apache-2.0</license>

  <depend>rclpy</depend>
  <depend>feddpr_msgs</depend>
  <depend>feddpr_core</depend>
  <depend>std_msgs</depend>
  <depend>geometry_msgs</depend>
  <depend>feddpr_sim</depend>
  <depend>feddpr_agents</depend>
  <depend>nav_msgs</depend>
  <depend>visualization_msgs</depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-torch</exec_depend>
  <exec_depend>launch_ros</exec_depend>      <!-- the launch files only -->
  <exec_depend>ros2launch</exec_depend>
  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
