"""The rtm3d node's odometry input over real rclpy + Fast DDS (issue 24 item 3): with ``odom_topic`` set
and tracking on, Odometry and images go in, ``tracked_objects`` comes out with velocities over ground,
and ``track_markers`` while someone subscribes; the managed node subscribes to odometry only while active.

A private ROS context on this module's domain (conftest.dds_domain) and a per-pid namespace. The
detector is a stub: the test is about the wiring, the tracking itself is test_node_tracking's.
"""
from __future__ import annotations

import os
import threading
import time
from typing import List

import numpy as np
import pytest
from builtin_interfaces.msg import Time
from nav_msgs.msg import Odometry
from rclpy.executors import SingleThreadedExecutor
from rclpy.lifecycle import TransitionCallbackReturn
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile, qos_profile_sensor_data
from rtm3d_msgs.msg import TrackedObject3DArray
from sensor_msgs.msg import CameraInfo, Image
from std_msgs.msg import Header
from visualization_msgs.msg import Marker, MarkerArray

from msg_adapters import bgr_to_image_msg, projection_to_camera_info
from rtm3d_core.core.detection import Detection
from rtm3d_ros.lifecycle_node import Rtm3dLifecycleNode
from rtm3d_ros.node import Rtm3dNode
from conftest import dds_domain
from doubles import StubDetector

pytestmark = pytest.mark.dds

W, H = 320, 96
DOMAIN_ID = dds_domain("odom")
NAMESPACE = f"/odom_{os.getpid()}"
FRAME = "cam_front_optical"
SPEED = 10.0  # m/s, the ego along its optical z
RELIABLE = QoSProfile(depth=100)


class ParkedAndFollowing(StubDetector):
    """A parked car (40 m ahead at the start) and a car driving 15 m ahead at the ego's speed, one 0.1 s
    step per processed frame (the frames are sent one at a time, so the stamps advance with them)."""

    def detect(self, image, P, decode=None):
        k = len(self.calls)
        self.detections = [
            Detection("Car", 0.9, np.array([10.0, 20.0, 60.0, 70.0]), np.array([x, 1.65, z]),
                      np.array([1.5, 1.6, 3.9]), -np.pi / 2, 0.0,  # heading along +z, the road
                      covariance=np.diag([0.2, 0.05, 0.5, 0.05]) ** 2)
            for x, z in ((-3.0, 40.0 - SPEED * 0.1 * k), (3.0, 15.0))]
        return super().detect(image, P, decode)


def _stamp(t: float) -> Time:
    return Time(sec=3000 + int(t), nanosec=int(round((t % 1.0) * 1e9)))


def _odometry(t: float) -> Odometry:
    """The camera's own pose (child = the image's frame) in odom = the camera frame at t = 0."""
    msg = Odometry()
    msg.header = Header(stamp=_stamp(t), frame_id="odom")
    msg.child_frame_id = FRAME
    msg.pose.pose.position.z = SPEED * t
    msg.pose.pose.orientation.w = 1.0
    msg.twist.twist.linear.z = SPEED
    return msg


def test_odometry_in_tracked_objects_with_velocities_over_ground_out(context, P2):
    node = Rtm3dNode(detector=ParkedAndFollowing(), context=context, namespace=NAMESPACE,
                     parameter_overrides=[Parameter("tracking", value=True), Parameter("odom_topic", value="/odom")])
    peer = Node("camera_odometry_recorder", context=context, namespace=NAMESPACE)
    lock = threading.Lock()
    objects: List[TrackedObject3DArray] = []
    markers: List[MarkerArray] = []

    def keep(store):
        def callback(msg):
            with lock:
                store.append(msg)
        return callback

    pub_image = peer.create_publisher(Image, "image", qos_profile_sensor_data)
    pub_info = peer.create_publisher(CameraInfo, "camera_info", qos_profile_sensor_data)
    pub_odom = peer.create_publisher(Odometry, "/odom", QoSProfile(depth=10))  # reliable, as most drivers
    peer.create_subscription(TrackedObject3DArray, "tracked_objects", keep(objects), RELIABLE)
    peer.create_subscription(MarkerArray, "track_markers", keep(markers), RELIABLE)
    # The node's own executor (rtm3d_ros.node.main); rclpy's MultiThreadedExecutor can starve its worker
    # on a 2-core machine (test_tracking_bag_dds.py).
    executor = SingleThreadedExecutor(context=context)
    for n in (node, peer):
        executor.add_node(n)
    thread = threading.Thread(target=executor.spin, daemon=True)
    thread.start()

    def wait_for(predicate, timeout: float) -> bool:
        end = time.monotonic() + timeout
        while time.monotonic() < end and not predicate():
            time.sleep(0.01)
        return predicate()

    try:
        assert node.sub_odometry is not None and node.sub_odometry.topic_name == "/odom"
        assert wait_for(lambda: pub_odom.get_subscription_count() > 0 and pub_image.get_subscription_count() > 0
                        and node.pub_tracked_objects.get_subscription_count() > 0
                        and node.pub_track_markers.get_subscription_count() > 0, 10.0), "discovery"
        pub_info.publish(projection_to_camera_info(P2, W, H, Header(frame_id=FRAME)))
        assert wait_for(lambda: node.processor.has_camera_info, 10.0)
        pixels = np.random.default_rng(0).integers(0, 255, (H, W, 3), dtype=np.uint8)
        for i in range(12):  # 10 Hz images, 20 Hz odometry: the image's stamp and 50 ms after it first
            t = 0.1 * i
            for ts in (t, t + 0.05):
                pub_odom.publish(_odometry(ts))
            assert wait_for(lambda: node.stats.odometry_received >= 2 * (i + 1), 10.0), f"odometry of frame {i}"
            pub_image.publish(bgr_to_image_msg(pixels, Header(stamp=_stamp(t), frame_id=FRAME)))
            assert wait_for(lambda: len(objects) > i, 20.0), f"no tracked_objects for frame {i}"
    finally:
        executor.shutdown(timeout_sec=5.0)
        thread.join(timeout=5.0)
        node.destroy_node()
        peer.destroy_node()
    last = objects[-1]
    assert last.velocity_over_ground and last.header.frame_id == FRAME
    assert (last.header.stamp.sec, last.header.stamp.nanosec) == (3001, 100_000_000)
    assert [len(m.objects) for m in objects[:2]] == [0, 0] and len(last.objects) == 2
    parked, following = sorted(last.objects, key=lambda o: o.bbox.center.position.x)
    assert np.hypot(parked.velocity.twist.linear.x, parked.velocity.twist.linear.z) < 1.0, parked.velocity
    assert abs(following.velocity.twist.linear.z - SPEED) < 1.0, following.velocity  # over ground: the ego's speed
    assert len(np.asarray(parked.velocity.covariance)) == 36 and parked.hits >= 10 and not parked.coasting
    assert markers and markers[-1].markers[0].action == Marker.DELETEALL
    labels = [m.text for m in markers[-1].markers if m.ns == "rtm3d_tracks/labels"]
    assert len(labels) == 2 and all(text.startswith("Car ") and text.endswith(" m/s") for text in labels)


def test_the_managed_node_subscribes_to_odometry_only_while_active(context):
    node = Rtm3dLifecycleNode(detector=StubDetector(), context=context, namespace=NAMESPACE + "_lc",
                              parameter_overrides=[Parameter("odom_topic", value="odom")])
    try:
        assert node.trigger_configure() == TransitionCallbackReturn.SUCCESS and node.sub_odometry is None
        assert node.pub_tracked_objects.topic_name == f"{NAMESPACE}_lc/tracked_objects"
        assert node.trigger_activate() == TransitionCallbackReturn.SUCCESS
        assert node.sub_odometry is not None and node.sub_odometry.topic_name == f"{NAMESPACE}_lc/odom"
        node.trigger_deactivate()
        assert node.sub_odometry is None
    finally:
        node.destroy_node()
