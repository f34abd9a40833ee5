<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>bilinear_aod_ros</name>
  <version>0.1.0</version>
  <description>rclpy nodes of the bilinear_aod active object detection graph (viewpoint server, policy, detector stub, episode recorder): thin shells around the logic in the bilinear_aod Python package, with launch and parameter files.</description>
  <maintainer email="bilinear-aod@example.com">bilinear_aod developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>bilinear_aod_interfaces</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>launch</exec_depend>
  <exec_depend>launch_ros</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>rclpy</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>std_msgs</exec_depend>

  <test_depend>ament_copyright</test_depend>
  <test_depend>ament_flake8</test_depend>
  <test_depend>ament_pep257</test_depend>
  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
