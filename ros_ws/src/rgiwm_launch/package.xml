<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>rgiwm_launch</name>
  <version>0.1.0</version>
  <description>The one graph launcher of rgiwm: which processes a backend runs, their parameter files and namespaces, the expected publishers of every topic, start-up (recorder readiness and the arming handshake seen in the ROS graph), supervision, ordered shutdown and one exit code; a ROS domain per run.</description>
  <maintainer email="rgiwm@vehicle-motion-lab.org">rgiwm developers</maintainer>
  <license>Apache-2.0</license>
  <exec_depend>rclpy</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>rgiwm_common</exec_depend>
  <exec_depend>rgiwm_sim</exec_depend>
  <exec_depend>rgiwm_control</exec_depend>
  <exec_depend>rgiwm_bags</exec_depend>
  <!-- lab and car: the bridge's parameter readers, its executable -->
  <exec_depend>rgiwm_can_bridge</exec_depend>
  <!-- lab: the lab car's executable and its parameter file -->
  <exec_depend>rgiwm_lab</exec_depend>
  <test_depend>python3-pytest</test_depend>
  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
