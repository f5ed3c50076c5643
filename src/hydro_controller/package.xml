<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>hydro_controller</name>
  <version>0.1.0</version>
  <description>mRBFNN-RISE, feedback-linearization and PID controllers for hydraulic manipulators.</description>
  <maintainer email="hydro@example.com">hydro team</maintainer>
  <license>Apache-2.0</license>
  <exec_depend>hydro_common</exec_depend>
  <exec_depend>hydro_model</exec_depend>
  <exec_depend>hydro_ros</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-numba</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>pinocchio</exec_depend>
  <exec_depend>rclpy</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>trajectory_msgs</exec_depend>
  <test_depend>python3-pytest</test_depend>
  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
