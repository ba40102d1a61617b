<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>stent_instantiation</name>
  <version>0.1.0</version>
  <description>
    Real-time 3D shape instantiation of a deployed fenestrated stent graft from a single
    fluoroscopy frame: marker detection, RPnP pose per stent segment, graft-gap
    interpolation, fenestration and scallop target paths for a catheter-robot planner.
  </description>
  <maintainer email="stent-instantiation@example.org">stent_instantiation developers</maintainer>
  <license>Apache-2.0</license>

  <!-- Every ROS package imported in stent_instantiation/, msg_adapters/ and launch/
       (test/test_package_xml.py compares this list with the imports). -->
  <exec_depend>rclpy</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>nav_msgs</exec_depend>
  <exec_depend>visualization_msgs</exec_depend>
  <exec_depend>shape_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <!-- lifecycle nodes (rclpy.lifecycle) and the /tf_static C-arm transform (issue #18) -->
  <exec_depend>lifecycle_msgs</exec_depend>
  <exec_depend>tf2_msgs</exec_depend>

  <!-- ros2 launch stent_instantiation stent_instantiation.launch.py / bringup.launch.py -->
  <exec_depend>launch</exec_depend>
  <exec_depend>launch_ros</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <!-- only for use_rviz:=true -->
  <exec_depend>rviz2</exec_depend>

  <!-- Python: rosdep keys (rosdistro rosdep/python.yaml) -->
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-opencv</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-tqdm</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <!-- pip-only keys (no Ubuntu package): rosdep installs them with pip -->
  <exec_depend>python3-trimesh-pip</exec_depend>
  <exec_depend>python3-onnxruntime-pip</exec_depend>
  <!-- rosbags (record-sim, play, the shipped test bag) is on PyPI only and rosdistro has
       no key for it: this package defines python3-rosbags-pip in its rosdep.yaml. Add the
       line "yaml file://<path of this package>/rosdep.yaml" to a file in
       /etc/ros/rosdep/sources.list.d/ and run rosdep update; or pip install
       "rosbags>=0.11.9,<0.12" and skip this key in rosdep install (skip-keys option). -->
  <exec_depend>python3-rosbags-pip</exec_depend>

  <test_depend>python3-pytest</test_depend>
  <test_depend>python3-hypothesis</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
