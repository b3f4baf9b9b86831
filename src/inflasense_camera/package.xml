<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypenamespace="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>inflasense_camera</name>
  <version>0.1.0</version>
  <description>Camera driver node: OpenCV/V4L2 device or video file; fisheye calibration.</description>
  <maintainer email="dev@inflasense.invalid">inflasense developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>inflasense_common</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-opencv</exec_depend>
  <exec_depend>python3-yaml</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
