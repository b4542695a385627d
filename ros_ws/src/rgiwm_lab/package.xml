<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>rgiwm_lab</name>
  <version>0.1.0</version>
  <description>The car side of the lab: the fake car (inverters, the simulator's plant, encoder frames over CAN, real time and lockstep), its transmit fault injection, and the lab car (the fake car with the plant's ground truth on ROS).</description>
  <maintainer email="rgiwm@vehicle-motion-lab.org">rgiwm developers</maintainer>
  <license>Apache-2.0</license>
  <exec_depend>rclpy</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>rgiwm_interfaces</exec_depend>
  <exec_depend>rgiwm_common</exec_depend>
  <!-- the plant core and the ground-truth publisher -->
  <exec_depend>rgiwm_sim</exec_depend>
  <!-- the frame codec, the bus and fake car parameters -->
  <exec_depend>rgiwm_can_bridge</exec_depend>
  <exec_depend>python3-can</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <test_depend>python3-pytest</test_depend>
  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
