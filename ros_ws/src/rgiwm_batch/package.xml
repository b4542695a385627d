<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>rgiwm_batch</name>
  <version>0.1.0</version>
  <description>In-process closed loop of plant and controllers without ROS (one numba kernel over many parameter sets) and the robustness sweeps built on it.</description>
  <maintainer email="rgiwm@vehicle-motion-lab.org">rgiwm developers</maintainer>
  <license>Apache-2.0</license>
  <exec_depend>rgiwm_common</exec_depend>
  <exec_depend>rgiwm_sim</exec_depend>
  <exec_depend>rgiwm_control</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <test_depend>python3-pytest</test_depend>
  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
