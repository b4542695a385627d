<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>rgiwm_can_bridge</name>
  <version>0.1.0</version>
  <description>Encoder/inverter CAN bridge of the two rear RG-IWMs (python-can, DBC codec via cantools) with a command watchdog that ends every fault in zero torque.</description>
  <maintainer email="rgiwm@vehicle-motion-lab.org">rgiwm developers</maintainer>
  <license>Apache-2.0</license>
  <exec_depend>rclpy</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>rgiwm_common</exec_depend>
  <!-- python-can, cantools, crccheck, numpy: pinned in the repository's requirements.txt -->
  <exec_depend>python3-can</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <test_depend>python3-pytest</test_depend>
  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
