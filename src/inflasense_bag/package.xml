<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypenamespace="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>inflasense_bag</name>
  <version>0.1.0</version>
  <description>Bag files on rosbags: reader and writer, message types and QoS, per-topic series, the recorder and the player.</description>
  <maintainer email="dev@inflasense.invalid">inflasense developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>inflasense_common</exec_depend>
  <exec_depend>rclpy</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-rosbags-pip</exec_depend>
  <exec_depend>python3-yaml</exec_depend>

  <!-- optional: compression.zstd, imported only to read message-compressed bags (Python >= 3.14 stdlib) -->
  <!-- optional: backports.zstd, the same before Python 3.14 (pip: backports.zstd) -->

  <test_depend>sensor_msgs</test_depend>
  <test_depend>std_msgs</test_depend>
  <test_depend>test_msgs</test_depend>
  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
