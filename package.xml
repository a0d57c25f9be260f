<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>pwl_identifier</name>
  <version>0.1.0</version>
  <description>
    Online and offline identification of mechanical systems with symmetric piecewise-linear
    springs (clearances, stops, impacts): mass, damping, primary and secondary stiffness and knot,
    by the two-step method of Cao, Lu, Hou and Guo (J. Sound Vib.), plus a simulator (pwl_sim)
    and MCAP bag tools.
  </description>
  <maintainer email="maintainers@pwl-identifier.invalid">pwl_identifier maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>trajectory_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>launch</exec_depend>
  <exec_depend>launch_ros</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <!-- threadpoolctl (optional: limits BLAS threads, pwl_identifier/threads.py) has no rosdep
       key, so it is not an exec_depend (rosdep install would fail): apt install
       python3-threadpoolctl, see README. -->
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <!-- The bag writer imports mcap, the reader zstandard and lz4 (compressed chunks). rosdep has
       no key for these three; its pip key mcap-ros2-support installs all of them (it requires
       mcap, which requires zstandard and lz4), and the tests use it as the independent reader. -->
  <exec_depend>mcap-ros2-support</exec_depend>

  <test_depend>ament_flake8</test_depend>
  <test_depend>python3-pytest</test_depend>
  <test_depend>python3-hypothesis</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
