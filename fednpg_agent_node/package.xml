<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>fednpg_agent_node</name>
  <version>0.1.0</version>
  <description>FedNPG-ADMM agent: local MuJoCo rollouts, Fisher-vector products, CG, the ADMM local step</description>
  <maintainer email="dev@fednpg-ros.invalid">fednpg-ros developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>fednpg_server_node</exec_depend>
  <exec_depend>msgs_adapter</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <!-- rosdep keys checked against ros/rosdistro rosdep/python.yaml (2026-08). There is no
       python3-torch-pip: python3-pytorch-pip is rosdep's pip key for torch (it also installs
       torchvision, and takes PyPI's newest torch; this project is tested with torch==2.13.0 CPU). -->
  <exec_depend>python3-pytorch-pip</exec_depend>
  <exec_depend>python3-gymnasium-pip</exec_depend>
  <exec_depend>python3-mujoco-pip</exec_depend>
  <!-- threadpoolctl has no rosdep key: pip install threadpoolctl -->

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
