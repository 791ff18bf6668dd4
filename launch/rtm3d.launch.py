"""Launch the rtm3d node: namespace, image / camera_info remaps, a parameters file, log level.

    ros2 launch rtm3d_ros rtm3d.launch.py                       # /image_rect + /camera_info -> /rtm3d/...
    ros2 launch rtm3d_ros rtm3d.launch.py namespace:=cam_front/rtm3d image:=/cam_front/image_rect \
        camera_info:=/cam_front/camera_info params_file:=/path/to/my_rtm3d.yaml

The node's topics are relative, so they live in the namespace: by default ``rtm3d`` (as yolo_ros
uses ``yolo``), giving /rtm3d/detections, /rtm3d/markers, /rtm3d/debug_image, which is what
config/rtm3d.rviz shows. The inputs default to image_proc's outputs in the root namespace
(/image_rect, /camera_info); relative remap targets resolve in the node's namespace.

Large images: the node is started with the package's Fast DDS profile for large messages
(config/fastdds_large_images.xml: shared memory with 32 MB segments), because its debug_image is a
full-size image and Fast DDS's default transports lose most of those between processes. A profile
the user already exported (FASTRTPS_DEFAULT_PROFILES_FILE / FASTDDS_DEFAULT_PROFILES_FILE) is kept;
``fastdds_profile:=/my/profile.xml`` picks another, ``fastdds_profile:=''`` none. The camera driver
publishing the images needs the same profile in *its* environment.

Managed node: ``lifecycle:=true`` starts ``rtm3d_lifecycle_node`` instead (same parameters and
topics; it waits unconfigured for a lifecycle manager, e.g. nav2_lifecycle_manager with
``node_names: [<namespace>/rtm3d]``, or ``ros2 lifecycle set``); add ``autostart:=true`` for it to
configure and activate by itself.

Ego motion: ``odom:=/odom`` subscribes the tracker to that nav_msgs/Odometry (the node's
``odom_topic``), for velocities over ground; left empty, the parameters file's ``odom_topic`` holds
(none by default). The camera's mount on the odometry's child frame (``camera_mount``) stays in the
parameters file.
"""
import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, GroupAction, SetEnvironmentVariable
from launch.conditions import IfCondition, UnlessCondition
from launch.substitutions import IfElseSubstitution, LaunchConfiguration, NotEqualsSubstitution
from launch_ros.actions import Node

from rtm3d_ros.dds_profile import PROFILE_ENV_VARS, large_data_profile


def generate_launch_description() -> LaunchDescription:
    default_params = os.path.join(get_package_share_directory("rtm3d_ros"), "config", "rtm3d.yaml")
    # The user's exported profile wins over the package's (either variable name, as rtm3d-play).
    default_profile = next((os.environ[v] for v in PROFILE_ENV_VARS if os.environ.get(v)), "") or large_data_profile()
    args = [
        DeclareLaunchArgument("namespace", default_value="rtm3d", description="namespace of the node and its topics"),
        DeclareLaunchArgument("image", default_value="/image_rect",
                              description="input image topic (rectified); compressed:=true adds /compressed"),
        DeclareLaunchArgument("camera_info", default_value="/camera_info", description="CameraInfo of that image"),
        DeclareLaunchArgument("params_file", default_value=default_params, description="node parameters (YAML)"),
        DeclareLaunchArgument("log_level", default_value="info", description="debug, info, warn, error"),
        DeclareLaunchArgument("lifecycle", default_value="false",
                              description="true: the managed node rtm3d_lifecycle_node (configure / activate "
                                          "through lifecycle_msgs) instead of rtm3d_node"),
        DeclareLaunchArgument("autostart", default_value="false",
                              description="with lifecycle:=true: configure and activate without a manager"),
        DeclareLaunchArgument("odom", default_value="",
                              description="nav_msgs/Odometry topic of the ego for the tracker (sets odom_topic; "
                                          "'' keeps the parameters file's)"),
        DeclareLaunchArgument("fastdds_profile", default_value=default_profile,
                              description="Fast DDS XML profile for the node ('' for none); the default "
                                          "carries full-size images over shared memory"),
    ]
    profile = LaunchConfiguration("fastdds_profile")
    use_profile = IfCondition(NotEqualsSubstitution(profile, ""))
    # Both names: Fast DDS 2.x (Jazzy) reads the first, 3.x the second.
    set_profile = [SetEnvironmentVariable(name, profile, condition=use_profile) for name in PROFILE_ENV_VARS]
    odom = LaunchConfiguration("odom")
    odom_given = NotEqualsSubstitution(odom, "")

    def rtm3d_node(overrides: dict, condition) -> Node:
        return Node(
            package="rtm3d_ros",
            executable=IfElseSubstitution(LaunchConfiguration("lifecycle"), if_value="rtm3d_lifecycle_node",
                                          else_value="rtm3d_node"),
            name="rtm3d",
            namespace=LaunchConfiguration("namespace"),
            # autostart is rtm3d_lifecycle_node's; rtm3d_node does not declare it and ignores it.
            parameters=[LaunchConfiguration("params_file"),
                        {"autostart": LaunchConfiguration("autostart"), **overrides}],
            remappings=[
                ("image", LaunchConfiguration("image")),
                ("camera_info", LaunchConfiguration("camera_info")),
            ],
            arguments=["--ros-args", "--log-level", LaunchConfiguration("log_level")],
            output="screen",
            emulate_tty=True,
            condition=condition,
        )

    # One of the two starts: an empty odom:= must not override the parameters file's odom_topic.
    nodes = [rtm3d_node({}, UnlessCondition(odom_given)), rtm3d_node({"odom_topic": odom}, IfCondition(odom_given))]
    # A scoped group: the variables reach this node, not whatever a parent launch file starts next.
    return LaunchDescription(args + [GroupAction(set_profile + nodes, scoped=True)])
