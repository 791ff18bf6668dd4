"""Launch the rtm3d node: namespace, image / camera_info remaps, a parameters file, log level.

    ros2 launch rtm3d_ros rtm3d.launch.py namespace:=cam_front image:=/cam_front/image_rect \
        camera_info:=/cam_front/camera_info params_file:=/path/to/my_rtm3d.yaml

The remap targets are resolved in the node's namespace when relative, as with any ROS 2 remap.
"""
import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node


def generate_launch_description() -> LaunchDescription:
    default_params = os.path.join(get_package_share_directory("rtm3d_ros"), "config", "rtm3d.yaml")
    args = [
        DeclareLaunchArgument("namespace", default_value="", description="namespace of the node and its topics"),
        DeclareLaunchArgument("image", default_value="image", description="input image topic (rectified)"),
        DeclareLaunchArgument("camera_info", default_value="camera_info", description="CameraInfo of that image"),
        DeclareLaunchArgument("params_file", default_value=default_params, description="node parameters (YAML)"),
        DeclareLaunchArgument("log_level", default_value="info", description="debug, info, warn, error"),
    ]
    node = Node(
        package="rtm3d_ros",
        executable="rtm3d_node",
        name="rtm3d",
        namespace=LaunchConfiguration("namespace"),
        parameters=[LaunchConfiguration("params_file")],
        remappings=[
            ("image", LaunchConfiguration("image")),
            ("camera_info", LaunchConfiguration("camera_info")),
        ],
        arguments=["--ros-args", "--log-level", LaunchConfiguration("log_level")],
        output="screen",
        emulate_tty=True,
    )
    return LaunchDescription(args + [node])
