<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>hydro_model</name>
  <version>0.1.0</version>
  <description>ROS-free model of a hydraulic manipulator: rigid body from the URDF (pinocchio), servo valves, cylinders and motors, hydraulics, disturbances, reference trajectories.</description>
  <maintainer email="hydro@example.com">hydro team</maintainer>
  <license>Apache-2.0</license>
  <exec_depend>hydro_common</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-numba</exec_depend>
  <exec_depend>pinocchio</exec_depend>
  <test_depend>python3-pytest</test_depend>
  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
