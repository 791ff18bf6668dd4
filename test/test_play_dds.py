"""rtm3d-play: a bag's messages delivered over DDS (localhost only, own domain id), QoS choice, errors."""
from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

pytest.importorskip("rosbags")
rclpy = pytest.importorskip("rclpy")

from rosbags.interfaces import QosDurability, QosReliability
from sensor_msgs.msg import CameraInfo, Image

from rtm3d_ros import bags, play
from conftest import dds_domain, ros_env

REPO = Path(__file__).resolve().parents[1]
FRAMES = 5
START = 1_000_000_000 * 1_000_000_000
PERIOD = 100_000_000  # 10 Hz


def _bag(path: Path) -> Path:
    with bags.BagWriter(path) as writer:
        writer.add_topic("/camera/camera_info", "sensor_msgs/msg/CameraInfo")
        writer.add_topic("/camera/image_raw", "sensor_msgs/msg/Image")
        for i in range(FRAMES):
            t = START + i * PERIOD
            image = Image(height=4, width=8, encoding="bgr8", step=24, data=bytes([i]) * 96)
            image.header.stamp = bags.ns_to_stamp(t)
            image.header.frame_id = "camera_optical_frame"
            info = CameraInfo(width=8, height=4)
            info.header = image.header
            writer.write("/camera/camera_info", t, info)
            writer.write("/camera/image_raw", t, image)
    return path


def _topic(reliability=QosReliability.RELIABLE, durability=QosDurability.VOLATILE) -> bags.BagTopic:
    q = bags.DEFAULT_QOS._replace(reliability=reliability, durability=durability)
    return bags.BagTopic("/t", "sensor_msgs/msg/Image", 1, (q,))


def test_publisher_qos_follows_recorded_offers():
    from rclpy.qos import DurabilityPolicy, ReliabilityPolicy

    default = play.publisher_qos(bags.BagTopic("/t", "sensor_msgs/msg/Image", 1))
    assert (default.reliability, default.durability, default.depth) == (
        ReliabilityPolicy.RELIABLE, DurabilityPolicy.VOLATILE, 10)
    assert play.publisher_qos(_topic(QosReliability.BEST_EFFORT)).reliability == ReliabilityPolicy.BEST_EFFORT
    latched = play.publisher_qos(_topic(durability=QosDurability.TRANSIENT_LOCAL))
    assert latched.durability == DurabilityPolicy.TRANSIENT_LOCAL


def test_play_errors_are_one_line(tmp_path, capsys):
    assert play.main([str(tmp_path / "missing")]) == 1
    err = capsys.readouterr().err.strip()
    assert err.startswith("rtm3d-play: error:") and "missing" in err and "\n" not in err
    bag = _bag(tmp_path / "bag")
    assert play.main([str(bag), "--topics", "/nope"]) == 1
    err = capsys.readouterr().err.strip()
    assert "no topic /nope" in err and "/camera/image_raw [sensor_msgs/msg/Image]" in err


def test_large_data_profile_by_default_user_choice_kept_and_opt_out(monkeypatch):
    from rtm3d_ros.dds_profile import PROFILE_ENV_VARS, large_data_profile, large_data_profile_env

    shipped = large_data_profile()
    assert shipped.endswith("config/fastdds_large_images.xml") and Path(shipped).is_file()
    assert large_data_profile_env({}) == {name: shipped for name in PROFILE_ENV_VARS}
    # the user's file wins; the other name gets the same file (Fast DDS 2 reads one, 3 the other)
    assert large_data_profile_env({"FASTDDS_DEFAULT_PROFILES_FILE": "/mine.xml"}) == {
        "FASTRTPS_DEFAULT_PROFILES_FILE": "/mine.xml"}
    assert large_data_profile_env({name: "/mine.xml" for name in PROFILE_ENV_VARS}) == {}
    for name in PROFILE_ENV_VARS:
        monkeypatch.delenv(name, raising=False)
    assert play.use_large_data_profile() == shipped and os.environ["FASTRTPS_DEFAULT_PROFILES_FILE"] == shipped
    monkeypatch.setenv("FASTRTPS_DEFAULT_PROFILES_FILE", "/mine.xml")
    assert play.use_large_data_profile() == "/mine.xml"
    parser = play.build_parser()
    assert parser.parse_args(["bag"]).large_data_profile is True
    assert parser.parse_args(["bag", "--no-large-data-profile"]).large_data_profile is False


@pytest.mark.dds
def test_play_delivers_bag_over_dds(tmp_path, monkeypatch):
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from rosgraph_msgs.msg import Clock

    domain = dds_domain("play")
    env = ros_env(domain)
    for key in ("ROS_DOMAIN_ID", "ROS_AUTOMATIC_DISCOVERY_RANGE"):
        monkeypatch.setenv(key, env[key])
    bag = _bag(tmp_path / "bag")

    context = rclpy.Context()
    rclpy.init(context=context, domain_id=domain)
    images, infos, clocks = [], [], []
    try:
        node = rclpy.create_node("play_test_sub", context=context)
        node.create_subscription(Image, "/camera/image_raw", lambda m: images.append((time.monotonic(), m)), 10)
        node.create_subscription(CameraInfo, "/camera/camera_info", infos.append, 10)
        node.create_subscription(Clock, "/clock", clocks.append,
                                 QoSProfile(depth=10, reliability=ReliabilityPolicy.BEST_EFFORT))
        executor = SingleThreadedExecutor(context=context)
        executor.add_node(node)
        proc = subprocess.Popen([sys.executable, "-m", "rtm3d_ros.play", str(bag), "--rate", "5", "--delay", "3"],
                                cwd=REPO, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        deadline = time.monotonic() + 40
        while time.monotonic() < deadline and (proc.poll() is None or len(images) < FRAMES):
            executor.spin_once(timeout_sec=0.05)
            if proc.poll() is not None:
                deadline = min(deadline, time.monotonic() + 2)  # player done: drain what is in flight
        output = proc.communicate(timeout=10)[0]
        assert proc.returncode == 0, output
        executor.shutdown()
        node.destroy_node()
    finally:
        context.try_shutdown()
    assert "published 10 messages on 2 topics" in output, output
    assert "not acknowledged" not in output, output
    assert [bags.stamp_to_ns(m.header.stamp) for _, m in images] == [START + i * PERIOD for i in range(FRAMES)]
    assert [bytes(m.data) for _, m in images] == [bytes([i]) * 96 for i in range(FRAMES)]
    assert images[0][1].header.frame_id == "camera_optical_frame"
    assert len(infos) == FRAMES and clocks
    assert all(START <= bags.stamp_to_ns(c.clock) <= START + (FRAMES - 1) * PERIOD for c in clocks)
    # Recorded spacing 100 ms at --rate 5 -> ~20 ms apart (loose: 2 shared cores).
    span = images[-1][0] - images[0][0]
    assert 0.04 < span < 1.0, span


@pytest.mark.dds
def test_play_loop_stops_cleanly_on_sigint(tmp_path):
    import signal

    env = ros_env(dds_domain("play_loop"))
    bag = _bag(tmp_path / "bag")
    proc = subprocess.Popen([sys.executable, "-m", "rtm3d_ros.play", str(bag), "--loop", "--rate", "10"],
                            cwd=REPO, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    time.sleep(2.0)
    assert proc.poll() is None  # --loop keeps playing
    proc.send_signal(signal.SIGINT)
    output = proc.communicate(timeout=15)[0]
    assert proc.returncode == 130, output
    assert "interrupted" in output and "Traceback" not in output, output
    assert "passes" in output  # looped at least twice (0.4 s of bag at --rate 10 is 40 ms a pass)
