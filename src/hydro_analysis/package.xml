<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>hydro_analysis</name>
  <version>0.1.0</version>
  <description>ROS-free analysis of hydro runs: metrics, reports and figures from bags, in-process runners (hydro-sim, hydro-compare, hydro-campaign).</description>
  <maintainer email="hydro@example.com">hydro team</maintainer>
  <license>Apache-2.0</license>
  <exec_depend>hydro_common</exec_depend>
  <exec_depend>hydro_model</exec_depend>
  <exec_depend>hydro_plant</exec_depend>
  <exec_depend>hydro_controller</exec_depend>
  <exec_depend>hydro_bag</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-numba</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-rosbags</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-dask</exec_depend>
  <exec_depend>python3-distributed</exec_depend>
  <test_depend>python3-pytest</test_depend>
  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
