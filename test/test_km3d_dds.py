"""The node on a file of the authors' release over real rclpy + Fast DDS: ``rtm3d_node -p
checkpoint:=model_last.pth`` (their {'epoch', 'state_dict'} format, random weights in their layout)
publishes a Detection3DArray per image of a camera in this process. Own domain id, discovery on
this host only.
"""
from __future__ import annotations

import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import List

import numpy as np
import pytest

rclpy = pytest.importorskip("rclpy")

from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import QoSProfile, qos_profile_sensor_data
from sensor_msgs.msg import CameraInfo, Image
from std_msgs.msg import Header
from vision_msgs.msg import Detection3DArray

from conftest import dds_domain, ros_env
from km3d_reference import OfficialRes18, official_file, randomised
from msg_adapters import bgr_to_image_msg, projection_to_camera_info

pytestmark = pytest.mark.dds

NODE_SCRIPT = Path(sys.executable).with_name("rtm3d_node")
DOMAIN_ID = dds_domain("km3d")
W, H = 320, 96  # small messages; the node resamples them to the network's 1280x384
P = np.array([[180.0, 0, 160.0, 0], [0, 180.0, 44.0, 0], [0, 0, 1, 0]])


@pytest.mark.skipif(not NODE_SCRIPT.exists(), reason="rtm3d_node not installed (pip install -e .)")
def test_node_runs_a_file_of_the_authors_release(tmp_path, context):
    official = official_file(tmp_path / "model_last.pth", randomised(OfficialRes18(), seed=4))
    proc = subprocess.Popen([str(NODE_SCRIPT), "--ros-args", "-r", "__ns:=/km3d", "-p", f"checkpoint:={official}",
                             "-p", "precision:=fp32", "-p", "far_field_zoom:=0.0"], env=ros_env(DOMAIN_ID),
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    lines: List[str] = []
    reader = threading.Thread(target=lambda: lines.extend(iter(proc.stdout.readline, "")), daemon=True)
    reader.start()
    peer = Node("camera", context=context, namespace="/km3d")
    received: List[Detection3DArray] = []
    peer.create_subscription(Detection3DArray, "detections", received.append, QoSProfile(depth=10))
    pub_image = peer.create_publisher(Image, "image", qos_profile_sensor_data)
    pub_info = peer.create_publisher(CameraInfo, "camera_info", qos_profile_sensor_data)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(peer)
    pixels = np.random.default_rng(0).integers(0, 255, (H, W, 3), dtype=np.uint8)
    sent = set()
    try:
        deadline = time.monotonic() + 240.0
        while time.monotonic() < deadline and not any("rtm3d ready" in line for line in lines):
            assert proc.poll() is None, "".join(lines)
            executor.spin_once(timeout_sec=0.2)
        assert any("rtm3d ready" in line for line in lines), "".join(lines)
        next_send = 0.0
        while time.monotonic() < deadline and len(received) < 2:
            if time.monotonic() >= next_send:
                stamp = len(sent) + 1
                header = Header(frame_id="camera")
                header.stamp.sec = stamp
                pub_info.publish(projection_to_camera_info(P, W, H, header=header))
                pub_image.publish(bgr_to_image_msg(pixels, header=header))
                sent.add(stamp)
                next_send = time.monotonic() + 2.0
            executor.spin_once(timeout_sec=0.1)
            assert proc.poll() is None, "".join(lines)
        assert len(received) >= 2, "".join(lines)
        assert all(msg.header.stamp.sec in sent and msg.header.frame_id == "camera" for msg in received)
        text = "".join(lines)
        assert "the authors' KM3D release" in text and "res_18" in text, text
        assert "input 1280x384" in text
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=15)
        except subprocess.TimeoutExpired:
            proc.kill()
        executor.shutdown()
        peer.destroy_node()
