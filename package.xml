<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>smartbeam_ros</name>
  <version>0.1.0</version>
  <description>Hardware-in-the-loop style vibration control of a piezo smart beam: Galerkin modal beam plant, PD and proxy-based sliding mode control with an adaptive approximation compensator (PSMC+AAC), rosbag2-compatible MCAP recording and analysis.</description>
  <maintainer email="maintainers@smartbeam-ros.example.com">smartbeam_ros maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>lifecycle_msgs</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>python3-mcap</exec_depend>
  <!-- the live view (live_node) and smartbeam bench's client of it; pip packages -->
  <exec_depend>python3-foxglove-sdk-pip</exec_depend>
  <exec_depend>python3-websockets</exec_depend>
  <!-- Dask, for smartbeam sweep on a cluster (imported only then) -->
  <exec_depend>python3-distributed</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
