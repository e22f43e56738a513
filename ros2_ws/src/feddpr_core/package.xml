<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>feddpr_core</name>
  <version>0.1.0</version>
  <description>What every feddpr package shares: the typed configuration (the paper's Table 2), hashing, credentials, run identity, the numeric contract, the model's chunked wire format, and the ROS helpers (QoS, parameters, entry points).</description>
  <maintainer email="feddpr-maintainers@example.com">feddpr maintainers</maintainer>
  <license>Apache-2.0</license>

  <depend>rclpy</depend>
  <depend>feddpr_msgs</depend>
  <depend>rcl_interfaces</depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>ros2launch</exec_depend>       <!-- launch_signals, for the launch files only -->
  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
