"""Launch the rtm3d node: namespace, image / camera_info remaps, a parameters file, log level.

    ros2 launch rtm3d_ros rtm3d.launch.py                       # /image_rect + /camera_info -> /rtm3d/...
    ros2 launch rtm3d_ros rtm3d.launch.py namespace:=cam_front/rtm3d image:=/cam_front/image_rect \
        camera_info:=/cam_front/camera_info params_file:=/path/to/my_rtm3d.yaml

The node's topics are relative, so they live in the namespace: by default ``rtm3d`` (as yolo_ros
uses ``yolo``), giving /rtm3d/detections, /rtm3d/markers, /rtm3d/debug_image, which is what
config/rtm3d.rviz shows. The inputs default to image_proc's outputs in the root namespace
(/image_rect, /camera_info); relative remap targets resolve in the node's namespace.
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
        DeclareLaunchArgument("namespace", default_value="rtm3d", description="namespace of the node and its topics"),
        DeclareLaunchArgument("image", default_value="/image_rect",
                              description="input image topic (rectified); compressed:=true adds /compressed"),
        DeclareLaunchArgument("camera_info", default_value="/camera_info", description="CameraInfo of that image"),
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
