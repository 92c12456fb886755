<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>bathy_fix</name>
  <version>0.1.0</version>
  <description>
    Absolute position fixes for AUVs by matching multibeam sonar ranges and DVL altitude
    against a bathymetry map (maximum-likelihood estimate with a Cramer-Rao bound
    covariance), and an EKF that fuses those fixes with INS dead reckoning.
  </description>
  <maintainer email="bathy_fix@example.com">bathy_fix team</maintainer>
  <license>Apache-2.0</license>

  <!-- ROS client library and messages (ROS layer only: bathy_fix/ros, bathy_fix/bag). -->
  <exec_depend>rclpy</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>nav_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <!-- The ROS interface (issue 18): services, lifecycle, RViz markers, /tf (tf2_msgs is not
       a PyPI wheel: make venv generates it, tools/gen_tf2_msgs.py), the launch file. -->
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>lifecycle_msgs</exec_depend>
  <exec_depend>visualization_msgs</exec_depend>
  <exec_depend>tf2_msgs</exec_depend>
  <exec_depend>launch</exec_depend>
  <exec_depend>launch_ros</exec_depend>

  <!-- Numerical core (bathy_fix/core). -->
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-pyproj</exec_depend>
  <exec_depend>python3-rasterio</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-tqdm</exec_depend>
  <!-- These come from PyPI (requirements.txt pins every version); rosdep may not resolve
       all of the keys below. -->
  <exec_depend>python3-numba</exec_depend>
  <exec_depend>python3-filterpy</exec_depend>
  <exec_depend>python3-rosbags</exec_depend>

  <test_depend>python3-pytest</test_depend>
  <test_depend>python3-hypothesis</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
