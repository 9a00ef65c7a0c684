<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>contiro_bringup</name>
  <version>0.1.0</version>
  <description>Graph launcher, rosbag2 record and replay, the demo run and its report</description>
  <maintainer email="dev@contiro.invalid">contiro developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>contiro_control</exec_depend>
  <exec_depend>contiro_drivers</exec_depend>
  <exec_depend>contiro_mock_hardware</exec_depend>
  <exec_depend>contiro_model</exec_depend>
  <exec_depend>contiro_perception</exec_depend>
  <exec_depend>contiro_planner</exec_depend>
  <exec_depend>contiro_ros_common</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>launch</exec_depend>
  <exec_depend>launch_ros</exec_depend>
  <exec_depend>nav_msgs</exec_depend>
  <exec_depend>rclpy</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>trajectory_msgs</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-rosbags-pip</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-tqdm</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
