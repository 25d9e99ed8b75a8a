<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>msgs_adapter</name>
  <version>0.1.0</version>
  <description>fednpg/1 wire format over std_msgs/Float64MultiArray, QoS, Fast DDS large-message profile, MCAP recording</description>
  <maintainer email="dev@fednpg-ros.invalid">fednpg-ros developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-cryptography</exec_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
