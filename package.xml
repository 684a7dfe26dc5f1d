<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>cf_recognition</name>
  <version>0.1.0</version>
  <description>
    Real-time contact-formation (CF) recognition for force-controlled assembly:
    per-CF Gaussian mixtures fitted by Expectation Maximization, a Bayesian classifier,
    a PyBullet KUKA LWR cube-in-corner simulator, an offline trainer/evaluator for
    rosbag2 recordings and a recognizer node.
  </description>
  <maintainer email="maintainers@cf-recognition.invalid">cf_recognition maintainers</maintainer>
  <license>Apache-2.0</license>

  <!-- Every key resolves in rosdep (rosdistro's jazzy/distribution.yaml for ROS packages,
       rosdep/python.yaml for the python3-* keys); test/test_package_xml.py keeps the list with
       the reason for each. threadpoolctl has no key: it is optional (cf_recognition/core/blas.py). -->
  <exec_depend>rclpy</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>lifecycle_msgs</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>launch</exec_depend>
  <exec_depend>launch_ros</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <!-- No Debian package of these two: rosdep installs them with pip. -->
  <exec_depend>python3-rosbags-pip</exec_depend>
  <exec_depend>python3-pybullet-pip</exec_depend>

  <test_depend>python3-pytest</test_depend>
  <test_depend>python3-sklearn</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
