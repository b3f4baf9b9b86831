<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypenamespace="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>inflasense_bringup</name>
  <version>0.1.0</version>
  <description>The inflasense command (launch profiles, record, play, echo, hz, info, generate, train, evaluate, bench, device tools) and the launch profiles' params files.</description>
  <maintainer email="dev@inflasense.invalid">inflasense developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>inflasense_analysis</exec_depend>
  <exec_depend>inflasense_bag</exec_depend>
  <exec_depend>inflasense_camera</exec_depend>
  <exec_depend>inflasense_common</exec_depend>
  <exec_depend>inflasense_elongation_ctrl</exec_depend>
  <exec_depend>inflasense_estimator</exec_depend>
  <exec_depend>inflasense_features</exec_depend>
  <exec_depend>inflasense_mocap_bridge</exec_depend>
  <exec_depend>inflasense_pressure</exec_depend>
  <exec_depend>inflasense_sim</exec_depend>
  <exec_depend>inflasense_tof</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>rclpy</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-tqdm</exec_depend>
  <exec_depend>python3-yaml</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
