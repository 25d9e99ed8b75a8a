<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>fednpg_server_node</name>
  <version>0.1.0</version>
  <description>FedNPG-ADMM server: aggregation of y_i, the trust-region step on theta, agent selection, checkpoints</description>
  <maintainer email="dev@fednpg-ros.invalid">fednpg-ros developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>msgs_adapter</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <!-- launch/federation.launch.py; it also starts fednpg_agent_node, which is not declared
       here because that package depends on this one (a cycle colcon refuses) -->
  <exec_depend>launch</exec_depend>
  <exec_depend>launch_ros</exec_depend>
  <!-- the live view's foxglove-sdk (Python) has no rosdep key: pip install foxglove-sdk -->

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
