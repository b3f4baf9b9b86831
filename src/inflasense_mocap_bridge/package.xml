<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypenamespace="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>inflasense_mocap_bridge</name>
  <version>0.1.0</version>
  <description>Vicon DataStream bridge and the transform into the actuator frame, mocap_node.</description>
  <maintainer email="dev@inflasense.invalid">inflasense developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>inflasense_common</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <!-- optional: motioncapture, imported only by the vicon backend's default DataStream client (pip: motioncapture) -->
  <!-- optional: pyvicon_datastream, imported only by the vicon backend's alternative client (pip: pyvicon-datastream) -->

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
