"""The live path over real DDS, every part its own process, full-size (KITTI 1242x375) images:
``rtm3d-synth`` -> ``rtm3d-make-bag`` -> ``rtm3d-play`` -> ``rtm3d_node`` (started as the README
says, with the Fast DDS profile the launch file gives it) -> a Detection3DArray subscriber here.

With Fast DDS's default transports most full-size frames are lost between processes (issue 11:
2 of 5 arrive); rtm3d-play's default large-data profile must make >= 95 % of them produce a
Detection3DArray. Own domain id, discovery limited to localhost, as test_node_dds / test_play_dds.
"""
from __future__ import annotations

import math
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Dict, List

import pytest

rclpy = pytest.importorskip("rclpy")
pytest.importorskip("rosbags")

from diagnostic_msgs.msg import DiagnosticArray
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import QoSProfile
from vision_msgs.msg import Detection3DArray

from rtm3d_ros.dds_profile import PROFILE_ENV_VARS, large_data_profile_env
from conftest import dds_domain, ros_env

pytestmark = pytest.mark.dds

BIN = Path(sys.executable).parent
FRAMES = 12
# The bag is 10 Hz: 2 Hz here. What is tested is transport (every full-size frame arriving), so the
# node runs one network pass: the demo model with its far-field pass took 0.22 s a frame in fp32 on 2
# CPU cores without AMX alone, 0.36-0.8 s under the test suite's load, and dropped frames at 2 Hz.
RATE = 0.2
DOMAIN_ID = dds_domain("live_path")


def _env() -> Dict[str, str]:
    env = ros_env(DOMAIN_ID)
    for name in PROFILE_ENV_VARS:  # the test decides who gets the profile, not the caller's shell
        env.pop(name, None)
    return env


class _Lines:
    """Reads a process's output on a thread (a full pipe would block the node)."""

    def __init__(self, proc: subprocess.Popen) -> None:
        self.lines: List[str] = []
        self._thread = threading.Thread(target=self._read, args=(proc,), daemon=True)
        self._thread.start()

    def _read(self, proc: subprocess.Popen) -> None:
        for line in proc.stdout:
            self.lines.append(line)

    def text(self) -> str:
        return "".join(self.lines)


@pytest.mark.skipif(not (BIN / "rtm3d_node").exists(), reason="console scripts not installed (pip install -e .)")
def test_full_size_bag_played_into_the_node_gives_a_detection_per_frame(tmp_path):
    t_start = time.monotonic()
    env = _env()
    data, bag = tmp_path / "synth", tmp_path / "bag"
    for cmd in ([str(BIN / "rtm3d-synth"), str(data), "--frames", str(FRAMES), "--seed", "3", "--quiet"],
                [str(BIN / "rtm3d-make-bag"), str(data), "--out", str(bag)]):
        done = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=60)
        assert done.returncode == 0, done.stdout + done.stderr
    assert "/camera/image_raw" in done.stdout and "/camera/camera_info" in done.stdout, done.stdout

    # The node as the README starts it, with the profile the way launch/rtm3d.launch.py gives it.
    node_env = dict(env, **large_data_profile_env(env))
    assert node_env.get(PROFILE_ENV_VARS[0], "").endswith("fastdds_large_images.xml")
    node_proc = subprocess.Popen(
        [str(BIN / "rtm3d_node"), "--ros-args", "-p", "use_sim_time:=true", "-r", "image:=/camera/image_raw",
         "-r", "camera_info:=/camera/camera_info", "-p", "far_field_zoom:=0.0"],
        env=node_env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    node_out = _Lines(node_proc)
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=DOMAIN_ID)
    play_proc = None
    detections: List[Detection3DArray] = []
    diagnostics: List = []
    try:
        sub = rclpy.create_node("live_path_test", context=context)
        sub.create_subscription(Detection3DArray, "/detections", detections.append, QoSProfile(depth=100))
        sub.create_subscription(DiagnosticArray, "/diagnostics", lambda m: diagnostics.extend(m.status),
                                QoSProfile(depth=100))
        executor = SingleThreadedExecutor(context=context)
        executor.add_node(sub)

        def spin_until(predicate, timeout: float) -> bool:
            end = time.monotonic() + timeout
            while time.monotonic() < end and not predicate():
                executor.spin_once(timeout_sec=0.05)
            return predicate()

        ready = spin_until(lambda: "rtm3d ready" in node_out.text() and sub.count_publishers("/detections") > 0
                           and sub.count_subscribers("/camera/image_raw") > 0, 30.0)
        assert ready, "node not up within 30 s:\n" + node_out.text()
        # --delay: the player's publishers must match the node before the first frame; discovery of a
        # new participant took up to 2.7 s here (localhost range, with or without the profile).
        play_proc = subprocess.Popen([str(BIN / "rtm3d-play"), str(bag), "--rate", str(RATE), "--delay", "4"],
                                     env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        play_out = _Lines(play_proc)
        spin_until(lambda: play_proc.poll() is not None, 30.0)
        spin_until(lambda: len(detections) >= FRAMES, 3.0)  # the last frame's detections in flight
        assert play_proc.wait(timeout=10) == 0, play_out.text()
    finally:
        if play_proc is not None and play_proc.poll() is None:
            play_proc.kill()
        node_proc.terminate()
        try:
            node_proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            node_proc.kill()
        context.try_shutdown()
    played = play_out.text()
    assert f"/camera/image_raw: {FRAMES}" in played and "fastdds_large_images.xml" in played, played
    stamps = {(m.header.stamp.sec, m.header.stamp.nanosec) for m in detections}
    assert len(stamps) == len(detections)  # one array per processed frame
    last = [s for s in diagnostics if s.name.endswith("rtm3d: detector")][-1:]
    report = {kv.key: kv.value for kv in last[0].values} if last else {}
    assert len(stamps) >= math.ceil(0.95 * FRAMES), (
        f"{len(stamps)} of {FRAMES} frames gave a Detection3DArray; node's counters {report}\n" + node_out.text())
    assert all(m.header.frame_id for m in detections)
    assert time.monotonic() - t_start < 60.0
