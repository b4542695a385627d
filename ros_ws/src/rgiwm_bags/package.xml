<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>rgiwm_bags</name>
  <version>0.1.0</version>
  <description>Run recording (rosbag2 MCAP via rosbags), the one definition of every run metric, the report and the rerun exporter.</description>
  <maintainer email="rgiwm@vehicle-motion-lab.org">rgiwm developers</maintainer>
  <license>Apache-2.0</license>
  <exec_depend>rclpy</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>rgiwm_interfaces</exec_depend>
  <exec_depend>rgiwm_common</exec_depend>
  <exec_depend>rgiwm_sim</exec_depend>
  <test_depend>python3-pytest</test_depend>
  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
