# rtm3d's own interfaces: tracked objects with velocities (vision_msgs has no velocity field). Built at
# set-up into the venv (scripts/setup_env.sh); on a Jazzy machine, colcon-build it beside rtm3d_ros.
cmake_minimum_required(VERSION 3.8)
project(rtm3d_msgs)
find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(std_msgs REQUIRED)
find_package(geometry_msgs REQUIRED)
find_package(vision_msgs REQUIRED)
rosidl_generate_interfaces(${PROJECT_NAME}
  msg/TrackedObject3D.msg
  msg/TrackedObject3DArray.msg
  DEPENDENCIES std_msgs geometry_msgs vision_msgs)
ament_export_dependencies(rosidl_default_runtime)
ament_package()
