"""Issue 24: the node over DDS keeps ids stable across the frames of a played bag.

A short coherent drive (rtm3d-synth --sequences: a few cars, 30 frames at 10 fps, 640x192), its bag
(rtm3d-make-bag: Image, CameraInfo and the ego's /odom), played by rtm3d-play (a process, over Fast
DDS on this module's domain) into the node in this process with tracking on and odom_topic /odom. The
detector is a test double giving the drive's labelled objects as boxes (doubles.TruthDetector): this
is about the chain bag -> player -> DDS -> node -> tracker -> 'tracks', not about the model.

Each labelled car that a track follows (nearest track within 1.5 m, one to one per frame) in at least
MIN_FRAMES of the received frames must be followed by one track id throughout: no id switch.
"""
from __future__ import annotations

import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Dict, List

import numpy as np
import pytest

rclpy = pytest.importorskip("rclpy")

from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile
from scipy.optimize import linear_sum_assignment
from vision_msgs.msg import Detection3DArray

from msg_adapters import optical_frame_offset
from rtm3d_core.kitti import read_tracking_calib
from rtm3d_core.synth.camera import SyntheticCamera
from rtm3d_core.synth.sequences import generate_sequences
from rtm3d_ros import bags
from rtm3d_ros.make_bag import make_bag
from rtm3d_ros.node import Rtm3dNode
from conftest import dds_domain, ros_env
from doubles import TruthDetector

pytestmark = pytest.mark.dds

REPO = Path(__file__).resolve().parents[1]
DOMAIN_ID = dds_domain("tracking_bag")
FRAMES = 30
SEED = 0  # a drive with seven cars in view most of the 30 frames (checked below: at least MIN_CARS followed)
MIN_FRAMES = 8  # a car followed this many frames counts
MIN_CARS = 4
GATE_M = 1.5


@pytest.fixture(scope="module")
def drive(tmp_path_factory):
    root = tmp_path_factory.mktemp("drive")
    generate_sequences(root / "drive", sequences=1, frames=FRAMES, seed=SEED, val_fraction=0.0,
                       camera=SyntheticCamera.kitti((640, 192)))
    summary = make_bag(root / "drive", root / "bag", sequence="0000")
    assert summary.odometry_topic == "/odom" and summary.frames == FRAMES
    return root / "drive", root / "bag"


def _play(bag: Path) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "rtm3d_ros.play", str(bag), "--delay", "2"], cwd=REPO,
                            env=ros_env(DOMAIN_ID), stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


def _received(context, detector, bag: Path) -> List[Detection3DArray]:
    """The node's 'tracks' arrays while the player plays the bag into it."""
    node = Rtm3dNode(detector=detector, context=context, namespace="/camera",
                     cli_args=["--ros-args", "-r", "image:=image_raw"],
                     parameter_overrides=[Parameter("tracking", value=True), Parameter("odom_topic", value="/odom")])
    peer = Node("tracks_recorder", context=context)
    lock, arrays = threading.Lock(), []

    def keep(msg: Detection3DArray) -> None:
        with lock:
            arrays.append(msg)

    peer.create_subscription(Detection3DArray, "/camera/tracks", keep, QoSProfile(depth=100))
    # The node's own executor (rtm3d_ros.node.main): with rclpy's MultiThreadedExecutor (3 threads) here the
    # node's worker was starved on a 2-core AMD EPYC (250-500 ms for some frames with this stub detector,
    # 30-60 % of the frames dropped at 10 Hz).
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    executor.add_node(peer)
    thread = threading.Thread(target=executor.spin, daemon=True)
    thread.start()
    try:
        proc = _play(bag)
        output = proc.communicate(timeout=40)[0]
        assert proc.returncode == 0, output
        deadline = time.monotonic() + 5.0  # the last frames may still be in the node
        while time.monotonic() < deadline and len(detector.frames_seen) > len(arrays):
            time.sleep(0.05)
        time.sleep(0.2)
    finally:
        executor.shutdown(timeout_sec=5.0)
        thread.join(timeout=5.0)
        node.destroy_node()
        peer.destroy_node()
    with lock:
        return list(arrays)


def _followed_by(drive: Path, detector: TruthDetector, arrays: List[Detection3DArray]) -> Dict[int, List[str]]:
    """Labelled car id -> the track ids that followed it, frame by frame (frames with a received array)."""
    offset = optical_frame_offset(read_tracking_calib(drive / "training" / "calib" / "0000.txt").P2)
    stamps = {bags.stamp_to_ns(a.header.stamp): a for a in arrays}
    start, period = bags.stamp_to_ns(arrays[0].header.stamp), 100_000_000
    followed: Dict[int, List[str]] = {}
    for stamp, array in sorted(stamps.items()):
        frame = int(round((stamp - start) / period)) + detector.frames_seen[0]
        rows = detector.labels.at_frame(frame)
        cars = rows[(rows.objects.type == "Car") & (rows.track_id >= 0)]
        if not len(cars) or not array.detections:
            continue
        # Track boxes: centre in the optical frame -> bottom-face centre in the labels' camera 0.
        tracked = np.array([[d.bbox.center.position.x, d.bbox.center.position.y + d.bbox.size.y / 2,
                             d.bbox.center.position.z] for d in array.detections]) - offset
        cost = np.linalg.norm(cars.objects.location[:, None, [0, 2]] - tracked[None, :, [0, 2]], axis=2)
        for i, j in zip(*linear_sum_assignment(cost)):
            if cost[i, j] < GATE_M:
                followed.setdefault(int(cars.track_id[i]), []).append(array.detections[j].id)
    return followed


def test_node_keeps_track_ids_over_a_played_drive(context, drive):
    root, bag = drive
    detector = TruthDetector(root)
    arrays = _received(context, detector, bag)
    assert detector.unknown == 0 and len(detector.frames_seen) >= FRAMES * 0.8, detector.frames_seen
    assert len(arrays) == len(detector.frames_seen)  # one tracks array per processed frame
    assert all(a.header.frame_id == "camera_optical_frame" for a in arrays)
    followed = {car: ids for car, ids in _followed_by(root, detector, arrays).items() if len(ids) >= MIN_FRAMES}
    assert len(followed) >= MIN_CARS, followed
    switches = {car: ids for car, ids in followed.items() if len(set(ids)) != 1}
    assert not switches, switches
