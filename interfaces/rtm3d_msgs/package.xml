<?xml version="1.0"?>
<package format="3">
  <name>rtm3d_msgs</name>
  <version>0.1.0</version>
  <description>rtm3d's tracked objects with velocities (TrackedObject3D, TrackedObject3DArray), made of vision_msgs and geometry_msgs types.</description>
  <maintainer email="maintainers@rtm3d.dev">rtm3d maintainers</maintainer>
  <license>Apache-2.0</license>
  <buildtool_depend>ament_cmake</buildtool_depend>
  <buildtool_depend>rosidl_default_generators</buildtool_depend>
  <depend>std_msgs</depend>
  <depend>geometry_msgs</depend>
  <depend>vision_msgs</depend>
  <exec_depend>rosidl_default_runtime</exec_depend>
  <member_of_group>rosidl_interface_packages</member_of_group>
  <export><build_type>ament_cmake</build_type></export>
</package>
