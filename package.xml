<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>uwr</name>
  <version>0.6.0</version>
  <description>
    Underwater wall-climbing robot (UWR): thruster-vehicle simulator, robust nonlinear
    predictive controller (RNPC) with NPC, sliding-mode and PI baselines, cosine reference
    path, and the offline reproduction of the paper's simulation study.
  </description>
  <maintainer email="uwr@example.org">uwr developers</maintainer>
  <license file="LICENSE">Apache-2.0</license>

  <!-- ament_python is the build type below, not a rosdep key -->
  <exec_depend>rclpy</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>nav_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>trajectory_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>lifecycle_msgs</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>casadi-pip</exec_depend>
  <!-- mcap, rosbags (and zstandard, lz4 for compressed bags) and foxglove-sdk (uwr_foxglove)
       have no rosdep key: pip install them (requirements.txt pins them); without one a
       program says so in one line -->

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
