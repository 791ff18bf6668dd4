<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>rtm3d_ros</name>
  <version>0.1.0</version>
  <description>RTM3D monocular 3D object detection (keypoints + geometric solver) as a ROS 2 node.</description>
  <maintainer email="maintainers@rtm3d.dev">rtm3d maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>visualization_msgs</exec_depend>
  <exec_depend>vision_msgs</exec_depend>
  <!-- tracked_objects: rtm3d's own interfaces, interfaces/rtm3d_msgs (colcon-build it beside this package) -->
  <exec_depend>rtm3d_msgs</exec_depend>
  <exec_depend>nav_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-opencv</exec_depend>
  <exec_depend>python3-tqdm</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>python3-pytorch-pip</exec_depend>
  <!-- the solver's compiled iterations (pip pin in requirements.txt: numba 0.68.0) -->
  <exec_depend>python3-numba</exec_depend>
  <!-- rtm3d-export and backend onnxruntime (pip pins in requirements.txt: onnx 1.23.1, onnxruntime 1.30.0) -->
  <exec_depend>python3-onnx-pip</exec_depend>
  <exec_depend>python3-onnxruntime-pip</exec_depend>
  <exec_depend>lifecycle_msgs</exec_depend>
  <exec_depend>launch</exec_depend>
  <exec_depend>launch_ros</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
