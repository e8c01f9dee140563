<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>dcur_nodes</name>
  <version>0.1.0</version>
  <description>
    The ROS 2 nodes of dcur-ros (simulator, logger, teacher, player, student, policy).
    They also need the pure-Python library dcur_ros (this repository's root, `pip install`),
    which has no rosdep key, together with its PyPI dependencies (torch, gymnasium[mujoco],
    rosbags, mcap): install it with pip into the Python that runs the nodes.
  </description>
  <maintainer email="dev@dcur-ros.org">dcur-ros developers</maintainer>
  <license>MIT</license>

  <!-- Not declared here because it has no rosdep key: dcur_ros (pip install from the repo root). -->
  <exec_depend>rclpy</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>dcur_interfaces</exec_depend>
  <exec_depend>python3-numpy</exec_depend>

  <test_depend>ament_flake8</test_depend>
  <test_depend>ament_pep257</test_depend>
  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
