<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>beam_observer</name>
  <version>0.1.0</version>
  <description>
    Real-time modal state estimation of a vibrating flexible beam carrying a
    rigid body on a spring: the Luenberger-type observer of Zuyev and Kalosha
    for infinite-dimensional vibrating structures, with a simulated plant,
    an observer node and a monitor node.
  </description>
  <maintainer email="maintainers@beam-observer.org">beam_observer developers</maintainer>
  <license>Apache-2.0</license>

  <!-- Every third-party import has its rosdep key here; test/test_package_xml.py
       compares this list with the imports of beam_observer/, launch/, test/, bench/. -->
  <exec_depend>rclpy</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>visualization_msgs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <!-- launch/beam_observer.launch.py and the `ros2 launch` command -->
  <exec_depend>launch</exec_depend>
  <exec_depend>launch_ros</exec_depend>
  <exec_depend>ros2launch</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <!-- the command line's and the demo's plots -->
  <exec_depend>python3-matplotlib</exec_depend>
  <!-- the compressed chunks of MCAP bags (recorded/scan.py: zstd, lz4) -->
  <exec_depend>python3-zstandard</exec_depend>
  <exec_depend>python3-lz4</exec_depend>
  <!-- rosbags (beam-observer replay/record/play): no rosdep key exists (rosdistro rosdep/python.yaml has none); pip install rosbags, see requirements.txt -->
  <!-- mcap (beam-observer replay reads MCAP files through it): no rosdep key exists, as for rosbags; pip install mcap, see requirements.txt -->

  <test_depend>ament_flake8</test_depend>
  <test_depend>ament_pep257</test_depend>
  <test_depend>lifecycle_msgs</test_depend>
  <test_depend>python3-pytest</test_depend>
  <test_depend>python3-pytest-timeout</test_depend>
  <test_depend>python3-hypothesis</test_depend>
  <!-- extended-precision references of the tests and benchmarks -->
  <test_depend>python3-mpmath</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
