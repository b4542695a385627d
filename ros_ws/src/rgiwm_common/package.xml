<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>rgiwm_common</name>
  <version>0.1.0</version>
  <description>What every rgiwm package shares, at the bottom of the dependency graph: the validating reader of parameter files in the ROS convention, the plant parameter dataclasses (Table III), the one definition of a gear collision and of every run metric, the kernels' array layouts (all without ROS import), and the node run loop with orderly SIGINT/SIGTERM shutdown (rclpy).</description>
  <maintainer email="rgiwm@vehicle-motion-lab.org">rgiwm developers</maintainer>
  <license>Apache-2.0</license>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>rclpy</exec_depend>
  <!-- cdr_ros.py: the raw JointState reader -->
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <test_depend>python3-pytest</test_depend>
  <!-- test_cdr.py: round trips against the serializer of the per-step messages -->
  <test_depend>geometry_msgs</test_depend>
  <test_depend>rosgraph_msgs</test_depend>
  <test_depend>rgiwm_interfaces</test_depend>
  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
