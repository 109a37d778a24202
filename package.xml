<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>gdm_ros</name>
  <version>0.1.0</version>
  <description>Group diffusion map imagination: a 3D point-cloud map imagined around the driven path from odometry and a few sparse range returns.</description>
  <maintainer email="gdm-ros@example.com">gdm_ros maintainers</maintainer>
  <license>Apache-2.0</license>

  <!-- Run dependencies: every import root under gdm_ros/ that is not the standard library (test/test_package.py
       holds the import -> key map). Keys are rosdep keys from ros/rosdistro rosdep/python.yaml, checked there. -->
  <exec_depend>rclpy</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>nav_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <!-- std_msgs: not imported directly; the Header of every message the node reads and writes. -->
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <!-- launch/imagine.launch.py; rviz2 is only started with use_rviz:=true, so it is not a dependency -->
  <exec_depend>launch_ros</exec_depend>
  <exec_depend>ros2launch</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <!-- torch: python3-torch is rosdep's key (apt python3-torch on Debian/Ubuntu); python3-pytorch-pip is a retired
       alias of it. requirements.txt pins the CPU wheel for pip installs. -->
  <exec_depend>python3-torch</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-tqdm</exec_depend>
  <!-- matplotlib: the PNG top views and the benchmark and synthetic-data figures. -->
  <exec_depend>python3-matplotlib</exec_depend>
  <!-- rosbags: rosbag2 reading and writing (gdm_ros/ros/bags/) and the node's map journal. -->
  <exec_depend>python3-rosbags-pip</exec_depend>
  <!-- mcap (the map journal's MCAP files) and fpsample (farthest-point sampling of the training blocks) have no
       rosdep key in rosdistro yet: these follow the python3-<name>-pip convention of pip-only keys, so a user
       without such a key in a rosdep source installs them with pip (requirements.txt). -->
  <exec_depend>python3-mcap-pip</exec_depend>
  <exec_depend>python3-fpsample-pip</exec_depend>

  <test_depend>python3-pytest</test_depend>
  <!-- mcap_ros2: the tests' independent reader of the journal's MCAP files (rosdep key mcap-ros2-support). -->
  <test_depend>mcap-ros2-support</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
