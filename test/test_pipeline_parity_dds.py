"""One pipeline: a bag through the live node over DDS and through rtm3d-replay, with the same non-default
parameters file, gives identical Detection3DArrays (issue 23: replay once built its detector with
none of the node's far-field, camera-height and ground settings).

The node is the real Rtm3dNode with ``--ros-args --params-file``; a peer node publishes each frame's
CameraInfo and Image and waits for its Detection3DArray before the next, so no frame is dropped.
"""
from __future__ import annotations

import threading
import time
from pathlib import Path
from typing import Dict

import pytest

rclpy = pytest.importorskip("rclpy")
pytest.importorskip("rosbags")

from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import QoSProfile, qos_profile_sensor_data
from sensor_msgs.msg import CameraInfo, Image
from vision_msgs.msg import Detection3DArray

from rtm3d_core.inference.settings import read_params_file
from rtm3d_core.synth import generate_dataset
from rtm3d_ros import bags, replay
from rtm3d_ros.make_bag import make_bag
from rtm3d_ros.node import Rtm3dNode
from rtm3d_ros.params import default_checkpoint
from conftest import dds_domain, private_ros_context

pytestmark = pytest.mark.dds

DOMAIN_ID = dds_domain("pipeline_parity")
FRAMES = 4
# Every pipeline setting away from its default, as a vehicle's parameters file would be.
PARAMS = """\
/**:
  ros__parameters:
    checkpoint: "{checkpoint}"
    precision: fp32
    far_field_zoom: 0.0
    ground_per_image: false
    camera_height: 1.5
    score_threshold: 0.3
    max_detections: 20
    classes: ["Car", "Pedestrian"]
"""


@pytest.fixture(scope="module")
def drive(tmp_path_factory):
    checkpoint = default_checkpoint()
    if not checkpoint:
        pytest.skip("the demo model models/rtm3d_demo.pt is not in this checkout")
    root = tmp_path_factory.mktemp("parity")
    generate_dataset(root / "synth", frames=FRAMES, seed=2323, val_fraction=0.0)
    make_bag(root / "synth", root / "bag")
    params = root / "vehicle.yaml"
    params.write_text(PARAMS.format(checkpoint=checkpoint))
    return root / "bag", params


def _bag_frames(bag: Path):
    """(CameraInfo, Image) per frame, as rclpy messages, in log order."""
    frames, info = [], None
    with bags.open_bag(bag) as reader:
        for m in bags.read_messages(reader):
            msg = bags.deserialize(m.data, m.msgtype)
            if isinstance(msg, CameraInfo):
                info = msg
            elif isinstance(msg, Image):
                frames.append((info, msg))
    return frames


def _stamp(msg) -> int:
    return msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec


def _node_output(bag: Path, params: Path) -> Dict[int, Detection3DArray]:
    got: Dict[int, Detection3DArray] = {}
    arrived = threading.Condition()
    for ctx in private_ros_context(DOMAIN_ID):
        node = Rtm3dNode(context=ctx, namespace="/camera",
                         cli_args=["--ros-args", "--params-file", str(params), "-r", "image:=image_raw"])
        peer = Node("bag_player", context=ctx, namespace="/camera")

        def on_detections(msg: Detection3DArray) -> None:
            with arrived:
                got[_stamp(msg)] = msg
                arrived.notify_all()

        peer.create_subscription(Detection3DArray, "detections", on_detections, QoSProfile(depth=10))
        pub_info = peer.create_publisher(CameraInfo, "camera_info", qos_profile_sensor_data)
        pub_image = peer.create_publisher(Image, "image_raw", qos_profile_sensor_data)
        # The node's own executor (rtm3d_ros.node.main); rclpy's MultiThreadedExecutor can starve its worker
        # on a 2-core machine (test_tracking_bag_dds.py).
        executor = SingleThreadedExecutor(context=ctx)
        executor.add_node(node)
        executor.add_node(peer)
        spinner = threading.Thread(target=executor.spin, daemon=True)
        spinner.start()
        try:
            deadline = time.monotonic() + 20
            while pub_image.get_subscription_count() == 0 and time.monotonic() < deadline:
                time.sleep(0.05)
            for info, image in _bag_frames(bag):
                for _ in range(10):  # best-effort QoS: publish again until this frame's array arrives
                    pub_info.publish(info)
                    time.sleep(0.05)
                    pub_image.publish(image)
                    with arrived:
                        if arrived.wait_for(lambda: _stamp(image) in got, timeout=5.0):
                            break
        finally:
            executor.shutdown(timeout_sec=2)
            node.destroy_node()
            peer.destroy_node()
    return got


def test_node_and_replay_give_identical_arrays_with_one_parameters_file(drive, tmp_path):
    bag, params = drive
    assert read_params_file(params)["far_field_zoom"] == 0.0  # the file is what both read
    out = tmp_path / "replayed"
    assert replay.main([str(bag), "--out", str(out), "--params-file", str(params), "--no-progress"]) == 0
    replayed: Dict[int, Detection3DArray] = {}
    with bags.open_bag(out) as reader:
        for m in bags.read_messages(reader, ["/camera/detections"]):
            msg = bags.deserialize(m.data, m.msgtype)
            replayed[_stamp(msg)] = msg
    assert len(replayed) == FRAMES

    live = _node_output(bag, params)
    assert sorted(live) == sorted(replayed), "the node published an array for every frame of the bag"
    boxes = sum(len(a.detections) for a in replayed.values())
    assert boxes > 0, "the scenes have cars: a comparison of empty arrays would prove nothing"
    classes = {r.hypothesis.class_id for a in replayed.values() for d in a.detections for r in d.results}
    assert classes <= {"Car", "Pedestrian"}  # the file's class filter applied
    for stamp, array in replayed.items():
        assert live[stamp] == array, f"frame {stamp}: the node and rtm3d-replay differ"


def test_replay_with_the_default_parameters_differs(drive, tmp_path):
    """The parameters file matters: without it (the defaults: far-field pass, per-image ground, the
    checkpoint's 0.4) the same bag gives other arrays, so the equality above is not vacuous."""
    bag, params = drive
    with_file, without = tmp_path / "a", tmp_path / "b"
    assert replay.main([str(bag), "--out", str(with_file), "--params-file", str(params), "--no-progress"]) == 0
    assert replay.main([str(bag), "--out", str(without), "--no-progress"]) == 0

    def arrays(path):
        with bags.open_bag(path) as reader:
            return [bags.deserialize(m.data, m.msgtype) for m in bags.read_messages(reader, ["/camera/detections"])]

    assert arrays(with_file) != arrays(without)
