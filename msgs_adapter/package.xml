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
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <!-- the system package (rosdep has no pip key for it); Ubuntu 24.04's is 41.x, which has
       every Ed25519 call signing.py makes -->
  <exec_depend>python3-cryptography</exec_depend>
  <!-- rosdep has no key for the mcap package itself: mcap-ros2-support (pip) depends on it -->
  <exec_depend>mcap-ros2-support</exec_depend>
  <exec_depend>python3-rosbags-pip</exec_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
