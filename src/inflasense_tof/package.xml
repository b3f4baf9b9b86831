<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypenamespace="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>inflasense_tof</name>
  <version>0.1.0</version>
  <description>VL6180X time-of-flight driver (LabJack T7 I2C, Linux I2C), linear calibration, tof_node.</description>
  <maintainer email="dev@inflasense.invalid">inflasense developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>inflasense_common</exec_depend>
  <exec_depend>inflasense_labjack</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <!-- optional: smbus2, imported only by the i2cdev backend (pip: smbus2; rosdep python3-smbus2) -->

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
