"""rtm3d_ros.bags (rosbags container + rclpy CDR) and rtm3d-make-bag (KITTI folder -> camera bag)."""
from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
import yaml

pytest.importorskip("rosbags")
pytest.importorskip("rclpy")

from sensor_msgs.msg import CameraInfo, Image
from vision_msgs.msg import Detection3DArray

from rtm3d_core.kitti import read_calib
from rtm3d_core.synth import generate_dataset
from rtm3d_ros import bags, make_bag


@pytest.fixture(scope="module")
def kitti_root(tmp_path_factory) -> Path:
    """Four synthetic frames at 320x96; frame 000002 re-saved at another size (KITTI's sizes vary)."""
    root = tmp_path_factory.mktemp("kitti")
    generate_dataset(root, frames=4, seed=3, image_size=(320, 96))
    small = root / "training" / "image_2" / "000002.png"
    cv2.imwrite(str(small), cv2.resize(cv2.imread(str(small)), (300, 90)))
    return root


def _image(stamp_ns: int, width: int = 3, height: int = 2, frame_id: str = "cam") -> Image:
    msg = Image(height=height, width=width, encoding="bgr8", step=3 * width)
    msg.data = bytes(range(height * 3 * width))
    msg.header.stamp = bags.ns_to_stamp(stamp_ns)
    msg.header.frame_id = frame_id
    return msg


# ------------------------------------------------------------------------------ bags.py
def test_typestore_knows_vision_msgs_and_jazzy_types():
    store = bags.typestore()
    for name in ("vision_msgs/msg/Detection3DArray", "vision_msgs/msg/Detection2DArray",
                 "visualization_msgs/msg/MarkerArray", "sensor_msgs/msg/Image", "sensor_msgs/msg/CameraInfo"):
        msgdef, _ = store.generate_msgdef(name, ros_version=2)
        assert msgdef and store.hash_rihs01(name).startswith("RIHS01_")
    assert bags.message_class("vision_msgs/msg/Detection3DArray") is Detection3DArray
    assert bags.message_class("sensor_msgs/Image") is Image  # ROS 1 spelling
    with pytest.raises(LookupError, match="not installed"):
        bags.message_class("no_such_pkg/msg/Thing")


@pytest.mark.parametrize("storage", bags.STORAGES)
def test_write_read_round_trip(tmp_path, storage):
    path = tmp_path / "bag"
    with bags.BagWriter(path, storage) as writer:
        writer.add_topic("/cam/image", "sensor_msgs/msg/Image")
        writer.add_topic("/det", "vision_msgs/msg/Detection3DArray")
        writer.write("/cam/image", 20, _image(7_000_000_123))
        writer.write("/det", 10, Detection3DArray())
        writer.write("/cam/image", 30, bags.serialize(_image(8)))  # raw bytes are stored as given
    assert bags.bag_storage(path) == storage
    meta = yaml.safe_load((path / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert meta["storage_identifier"] == storage and meta["message_count"] == 3
    topics = bags.list_topics(path)
    assert [(t.name, t.msgtype, t.count) for t in topics.values()] == [
        ("/cam/image", "sensor_msgs/msg/Image", 2), ("/det", "vision_msgs/msg/Detection3DArray", 1)]
    assert topics["/cam/image"].digest == bags.typestore().hash_rihs01("sensor_msgs/msg/Image")
    with bags.open_bag(path) as reader:
        msgs = list(bags.read_messages(reader))
        only_images = list(bags.read_messages(reader, ["/cam/image"]))
    assert [(m.topic, m.log_time) for m in msgs] == [("/det", 10), ("/cam/image", 20), ("/cam/image", 30)]
    assert len(only_images) == 2
    image = bags.deserialize(msgs[1].data, msgs[1].msgtype)
    assert isinstance(image, Image) and bags.stamp_to_ns(image.header.stamp) == 7_000_000_123
    assert image.header.frame_id == "cam" and bytes(image.data) == bytes(range(18))


def test_writer_refuses_existing_and_overwrite_only_removes_bags(tmp_path):
    path = tmp_path / "bag"
    with bags.BagWriter(path) as writer:
        writer.add_topic("/a", "sensor_msgs/msg/Image")
    with pytest.raises(bags.BagError, match="exists already.*--overwrite"):
        bags.BagWriter(path)
    with bags.BagWriter(path, overwrite=True) as writer:  # a bag folder is replaced
        writer.add_topic("/b", "sensor_msgs/msg/Image")
    assert list(bags.list_topics(path)) == ["/b"]
    precious = tmp_path / "src"
    precious.mkdir()
    (precious / "main.py").write_text("x = 1\n")
    with pytest.raises(bags.BagError, match="not a rosbag2 bag folder; not removing"):
        bags.BagWriter(precious, overwrite=True)
    assert (precious / "main.py").exists()


def test_bad_bag_paths_are_one_line_errors(tmp_path):
    (tmp_path / "file.db3").write_bytes(b"junk")
    (tmp_path / "empty").mkdir()
    bad_meta = tmp_path / "bad_meta"
    bad_meta.mkdir()
    (bad_meta / "metadata.yaml").write_text("rosbag2_bagfile_information: {version: 9}\n")
    other = tmp_path / "other"
    other.mkdir()
    (other / "metadata.yaml").write_text("rosbag2_bagfile_information: {storage_identifier: foo}\n")
    cases = {tmp_path / "missing": "no such bag", tmp_path / "file.db3": "not a bag folder",
             tmp_path / "empty": "no metadata.yaml", bad_meta: "unreadable rosbag2 metadata",
             other: "storage 'foo' is not supported"}
    for path, problem in cases.items():
        with pytest.raises(bags.BagError) as info:
            with bags.open_bag(path):
                pass
        assert problem in str(info.value) and str(path) in str(info.value) and "\n" not in str(info.value)


def test_corrupt_storage_file_is_a_bag_error(tmp_path):
    path = tmp_path / "bag"
    with bags.BagWriter(path) as writer:
        writer.add_topic("/a", "sensor_msgs/msg/Image")
        writer.write("/a", 1, _image(1))
    (path / "bag.db3").write_bytes(b"this is not sqlite" * 10)
    with pytest.raises(bags.BagError, match="cannot"):
        with bags.open_bag(path) as reader:
            list(bags.read_messages(reader))


# ------------------------------------------------------------------------------ make_bag.py
@pytest.mark.parametrize("storage", bags.STORAGES)
def test_make_bag_frames_stamps_and_cameras(kitti_root, tmp_path, storage):
    out = tmp_path / "bag"
    summary = make_bag.make_bag(kitti_root, out, storage=storage, rate=4.0, frame_id="cam0")
    assert summary.frames == 4 and summary.frame_ids == ["000000", "000001", "000002", "000003"]
    assert bags.bag_storage(out) == storage
    assert bags.bag_custom_data(out)[make_bag.KITTI_IDS_KEY] == "000000 000001 000002 000003"
    topics = bags.list_topics(out)
    assert {n: (t.msgtype, t.count) for n, t in topics.items()} == {
        "/camera/image_raw": ("sensor_msgs/msg/Image", 4), "/camera/camera_info": ("sensor_msgs/msg/CameraInfo", 4)}
    with bags.open_bag(out) as reader:
        msgs = [(m, bags.deserialize(m.data, m.msgtype)) for m in bags.read_messages(reader)]
    images = [(m, x) for m, x in msgs if isinstance(x, Image)]
    infos = [(m, x) for m, x in msgs if isinstance(x, CameraInfo)]
    start = make_bag.DEFAULT_START_NS
    assert [m.log_time for m, _ in images] == [start + i * 250_000_000 for i in range(4)]
    assert [m.log_time for m, _ in infos] == [m.log_time for m, _ in images]
    # Each frame: camera info logged first, same header; pixels are the PNG's; P is P2.
    assert [m.topic for m, _ in msgs[:2]] == ["/camera/camera_info", "/camera/image_raw"]
    for i, ((m, image), (_, info)) in enumerate(zip(images, infos)):
        assert bags.stamp_to_ns(image.header.stamp) == m.log_time and image.header.frame_id == "cam0"
        assert info.header == image.header and image.encoding == "bgr8"
        png = cv2.imread(str(kitti_root / "training" / "image_2" / f"{i:06d}.png"))
        assert (image.width, image.height) == (info.width, info.height) == (png.shape[1], png.shape[0])
        assert np.array_equal(np.frombuffer(bytes(image.data), np.uint8).reshape(png.shape), png)
        P2 = read_calib(kitti_root / "training" / "calib" / f"{i:06d}.txt").P2
        assert np.allclose(np.reshape(info.p, (3, 4)), P2)
    assert (images[2][1].width, images[2][1].height) == (300, 90)  # sizes may differ per frame


def test_make_bag_split_by_name_or_file_and_prefix(kitti_root, tmp_path):
    val = (kitti_root / "ImageSets" / "val.txt").read_text().split()
    summary = make_bag.make_bag(kitti_root, tmp_path / "a", split="val", topic_prefix="/front/")
    assert summary.frame_ids == val and summary.image_topic == "/front/image_raw"
    split = tmp_path / "mine.txt"
    split.write_text("3\n1\n")
    summary = make_bag.make_bag(kitti_root / "training", tmp_path / "b", split=str(split))
    assert summary.frame_ids == ["000003", "000001"]  # split order kept; ROOT may be training/ itself


def test_make_bag_cli(kitti_root, tmp_path, capsys):
    out = tmp_path / "bag"
    assert make_bag.main([str(kitti_root), "--out", str(out), "--storage", "mcap", "--no-progress"]) == 0
    assert "wrote 4 frames" in capsys.readouterr().out
    assert make_bag.main([str(kitti_root), "--out", str(out)]) == 1
    assert "exists already" in capsys.readouterr().err
    assert make_bag.main([str(tmp_path / "nowhere"), "--out", str(tmp_path / "x")]) == 1
    err = capsys.readouterr().err.strip()
    assert err.startswith("rtm3d-make-bag: error:") and "nowhere" in err and "\n" not in err
    assert make_bag.main([str(kitti_root), "--out", str(tmp_path / "y"), "--split", "nosuch"]) == 1
    assert "no such split file" in capsys.readouterr().err
    assert not (tmp_path / "y").exists()


def test_make_bag_missing_calib_leaves_no_bag(kitti_root, tmp_path):
    root = tmp_path / "copy"
    for sub in ("image_2", "calib"):
        (root / "training" / sub).mkdir(parents=True)
    for name in ("000000", "000001"):
        (root / "training" / "image_2" / f"{name}.png").write_bytes(
            (kitti_root / "training" / "image_2" / f"{name}.png").read_bytes())
    (root / "training" / "calib" / "000000.txt").write_text(
        (kitti_root / "training" / "calib" / "000000.txt").read_text())
    with pytest.raises(Exception, match="000001.txt"):
        make_bag.make_bag(root, tmp_path / "bag")
    assert not (tmp_path / "bag").exists()


def _copy_root(kitti_root: Path, dst: Path) -> Path:
    for sub in ("image_2", "calib"):
        (dst / "training" / sub).mkdir(parents=True)
        for path in sorted((kitti_root / "training" / sub).iterdir()):
            (dst / "training" / sub / path.name).write_bytes(path.read_bytes())
    return dst


def test_make_bag_reads_jpg_and_names_files_that_are_not_images(kitti_root, tmp_path):
    # A frame stored as .jpg used to be skipped without a word (4 of 5 frames written).
    root = _copy_root(kitti_root, tmp_path / "copy")
    image_dir = root / "training" / "image_2"
    png = image_dir / "000001.png"
    cv2.imwrite(str(image_dir / "000001.jpg"), cv2.imread(str(png)))
    png.unlink()
    cv2.imwrite(str(image_dir / "000003.BMP"), cv2.imread(str(image_dir / "000003.png")))
    (image_dir / "000003.png").unlink()
    (image_dir / "notes.txt").write_text("not a frame\n")
    summary = make_bag.make_bag(root, tmp_path / "bag")
    assert summary.frame_ids == ["000000", "000001", "000002", "000003"]
    assert summary.ignored == ["notes.txt"] and "ignored 1 files of image_2 that are not images: notes.txt" in \
        summary.format()
    with bags.open_bag(tmp_path / "bag") as reader:
        images = [bags.deserialize(m.data, m.msgtype) for m in bags.read_messages(reader, ["/camera/image_raw"])]
    for image, name in zip(images, ["000000.png", "000001.jpg", "000002.png", "000003.BMP"]):
        pixels = cv2.imread(str(image_dir / name))
        assert np.array_equal(np.frombuffer(bytes(image.data), np.uint8).reshape(pixels.shape), pixels), name
    # a split finds them too; two images for one frame are an error, not a guess
    (root / "ImageSets").mkdir()
    (root / "ImageSets" / "val.txt").write_text("1\n")
    assert make_bag.make_bag(root, tmp_path / "split", split="val").frame_ids == ["000001"]
    cv2.imwrite(str(image_dir / "000001.png"), cv2.imread(str(image_dir / "000001.jpg")))
    with pytest.raises(make_bag.KittiFormatError, match=r"frame 000001: several images \(000001.jpg, 000001.png\)"):
        make_bag.make_bag(root, tmp_path / "two")
    assert not (tmp_path / "two").exists()


def test_make_bag_non_finite_calib_is_one_line(kitti_root, tmp_path, capsys):
    root = _copy_root(kitti_root, tmp_path / "copy")
    calib = root / "training" / "calib" / "000002.txt"
    lines = calib.read_text().splitlines()
    row = next(i for i, line in enumerate(lines) if line.startswith("P2:"))
    values = lines[row].split()[1:]
    values[2] = "nan"
    lines[row] = "P2: " + " ".join(values)
    calib.write_text("\n".join(lines) + "\n")
    assert make_bag.main([str(root), "--out", str(tmp_path / "bag"), "--no-progress"]) == 1
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and err.startswith(f"rtm3d-make-bag: error: {calib}:{row + 1}: P2: "), err
    assert "not finite" in err
    assert not (tmp_path / "bag").exists()  # checked before the bag is created


def test_make_bag_sigterm_removes_the_partial_bag(kitti_root, tmp_path):
    # Ended by SIGTERM (timeout, a scheduler) as by Ctrl-C: one line, no half-written bag left
    # behind that the next tool (or --overwrite) would trip over.
    import os
    import signal
    import subprocess
    import sys
    import time

    root = tmp_path / "many"
    for sub in ("image_2", "calib"):
        (root / "training" / sub).mkdir(parents=True)
    image = kitti_root / "training" / "image_2" / "000000.png"
    calib = (kitti_root / "training" / "calib" / "000000.txt").read_text()
    for i in range(1000):  # hard links: writing them takes ~1 s, far longer than the signal takes
        os.link(image, root / "training" / "image_2" / f"{i:06d}.png")
        (root / "training" / "calib" / f"{i:06d}.txt").write_text(calib)
    exe = Path(sys.executable).with_name("rtm3d-make-bag")
    cmd = [str(exe)] if exe.exists() else [sys.executable, "-m", "rtm3d_ros.make_bag"]
    out = tmp_path / "bag"
    proc = subprocess.Popen(cmd + [str(root), "--out", str(out), "--storage", "mcap", "--no-progress"],
                            env=dict(os.environ, OMP_NUM_THREADS="1"), stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 60
    while not (out.is_dir() and any(p.stat().st_size > 0 for p in out.iterdir())):
        assert proc.poll() is None and time.monotonic() < deadline, proc.communicate()
        time.sleep(0.005)
    proc.send_signal(signal.SIGTERM)
    stdout, stderr = proc.communicate(timeout=60)
    assert proc.returncode == 128 + signal.SIGTERM, (stdout, stderr)
    assert stderr.strip() == f"rtm3d-make-bag: interrupted by SIGTERM; no bag written at {out}", stderr
    assert not out.exists()


def test_overwrite_accepts_the_leftovers_of_a_killed_writer(tmp_path):
    # SIGKILL or a power cut leaves storage files without metadata.yaml; --overwrite must take them.
    for folder, files in (("mcap", ["out_0.mcap"]), ("sqlite3", ["out_0.db3", "out_0.db3-journal"])):
        path = tmp_path / folder
        path.mkdir()
        for name in files:
            (path / name).write_bytes(b"")
        with bags.BagWriter(path, overwrite=True) as writer:
            writer.add_topic("/a", "sensor_msgs/msg/Image")
        assert list(bags.list_topics(path)) == ["/a"]
    mixed = tmp_path / "mixed"
    mixed.mkdir()
    (mixed / "x.mcap").write_bytes(b"")
    (mixed / "notes.txt").write_text("mine\n")
    with pytest.raises(bags.BagError, match="not a rosbag2 bag folder; not removing"):
        bags.BagWriter(mixed, overwrite=True)
    assert (mixed / "notes.txt").exists()


def test_a_truncated_mcap_gives_every_whole_message_before_the_cut(tmp_path):
    """A recorder killed mid-write leaves no summary: rosbags refuses the file ("File end magic is
    invalid"); every whole message before the cut is read instead, with one warning."""
    import logging

    from sensor_msgs.msg import Image

    path = tmp_path / "crashed"
    with bags.BagWriter(path, "mcap") as writer:
        writer.add_topic("/cam/image_raw", "sensor_msgs/msg/Image")
        for i in range(40):
            msg = Image(height=8, width=8, encoding="bgr8", step=24)
            msg.data = bytes([i]) * 192
            msg.header.stamp = bags.ns_to_stamp(1000 + i)
            writer.write("/cam/image_raw", 1000 + i, msg)
    mcap = next(path.glob("*.mcap"))
    data = mcap.read_bytes()
    first = data.find(bytes([5]) * 192)  # message 5's pixels
    mcap.write_bytes(data[: first + 100])  # cut inside message 5
    records = []
    handler = logging.Handler()
    handler.emit = records.append
    logging.getLogger("rtm3d_ros.bags").addHandler(handler)
    try:
        with bags.open_bag(path) as reader:
            topics = bags.list_topics(reader)
            got = list(bags.read_messages(reader))
    finally:
        logging.getLogger("rtm3d_ros.bags").removeHandler(handler)
    assert topics["/cam/image_raw"].count == 5 and topics["/cam/image_raw"].msgtype == "sensor_msgs/msg/Image"
    assert [m.log_time for m in got] == [1000, 1001, 1002, 1003, 1004]
    images = [bags.deserialize(m.data, m.msgtype) for m in got]
    assert [bytes(im.data)[0] for im in images] == [0, 1, 2, 3, 4] and images[4].width == 8
    assert len(records) == 1 and "recovered 5 whole messages" in records[0].getMessage()
    # a bag that is not cut still goes through rosbags, and one cut before any message is refused
    mcap.write_bytes(data[:40])
    with pytest.raises(bags.BagError, match="cannot open bag"):
        with bags.open_bag(path):
            pass


# ------------------------------------------------------------------------------ make_bag.py: drives
@pytest.fixture(scope="module")
def drives(tmp_path_factory) -> Path:
    """rtm3d-synth --sequences 2 --sequence-frames 6 at 5 fps (not the default 10), 320x96."""
    from rtm3d_core.synth.camera import SyntheticCamera
    from rtm3d_core.synth.sequences import generate_sequences

    root = tmp_path_factory.mktemp("drives")
    generate_sequences(root, sequences=2, frames=6, seed=5, fps=5.0, camera=SyntheticCamera.kitti((320, 96)))
    return root


def _drive_messages(bag: Path):
    with bags.open_bag(bag) as reader:
        return [(m, bags.deserialize(m.data, m.msgtype)) for m in bags.read_messages(reader)]


def test_make_bag_of_a_drive_stamps_at_its_fps_with_its_odometry(drives, tmp_path):
    from msg_adapters import optical_frame_offset
    from nav_msgs.msg import Odometry
    from scipy.spatial.transform import Rotation

    from rtm3d_core.kitti import read_tracking_calib
    from rtm3d_ros.drive_odometry import read_poses

    out = tmp_path / "bag"
    summary = make_bag.make_bag(drives, out, sequence="1", frame_id="cam0")
    assert summary.sequence == "0001" and summary.rate == 5.0 and summary.odometry_topic == "/odom"
    text = summary.format()
    assert "6 frames of sequence 0001 (5 Hz)" in text and "/odom [nav_msgs/msg/Odometry]" in text
    topics = bags.list_topics(out)
    assert {n: (t.msgtype, t.count) for n, t in topics.items()} == {
        "/camera/camera_info": ("sensor_msgs/msg/CameraInfo", 6), "/odom": ("nav_msgs/msg/Odometry", 6),
        "/camera/image_raw": ("sensor_msgs/msg/Image", 6)}
    custom = bags.bag_custom_data(out)
    frames = " ".join(f"{k:06d}" for k in range(6))
    assert custom[bags.KITTI_SEQUENCE_KEY] == "0001" and custom[bags.KITTI_SEQUENCE_FRAMES_KEY] == frames
    # object ids of OUT/object/ (frame_map.txt): sequence 1's frames follow sequence 0's six
    assert custom[bags.KITTI_IDS_KEY] == " ".join(f"{6 + k:06d}" for k in range(6))
    msgs = _drive_messages(out)
    assert [m.topic for m, _ in msgs[:3]] == ["/camera/camera_info", "/odom", "/camera/image_raw"]
    images = [(m, x) for m, x in msgs if isinstance(x, Image)]
    odom = [(m, x) for m, x in msgs if isinstance(x, Odometry)]
    start = make_bag.DEFAULT_START_NS
    assert [m.log_time for m, _ in images] == [start + k * 200_000_000 for k in range(6)]  # 1 / 5 fps apart
    assert [m.log_time for m, _ in odom] == [m.log_time for m, _ in images]
    png = cv2.imread(str(drives / "training" / "image_02" / "0001" / "000003.png"))
    assert np.array_equal(np.frombuffer(bytes(images[3][1].data), np.uint8).reshape(png.shape), png)
    # The pose is the optical frame's (the file's camera 0 moved by P2's offset t): same rotation,
    # translation p + (I - R) t.
    poses = read_poses(drives / "training" / "poses" / "0001.txt")
    t = optical_frame_offset(read_tracking_calib(drives / "training" / "calib" / "0001.txt").P2)
    assert 0.03 < np.linalg.norm(t) < 0.1
    for (m, msg), pose in zip(odom, poses):
        assert msg.header.frame_id == "odom" and msg.child_frame_id == "cam0"
        assert bags.stamp_to_ns(msg.header.stamp) == m.log_time
        q = msg.pose.pose.orientation
        assert np.allclose(Rotation.from_quat([q.x, q.y, q.z, q.w]).as_matrix(), pose[:3, :3], atol=1e-7)
        p = msg.pose.pose.position
        assert np.allclose([p.x, p.y, p.z], pose[:3, 3] + t - pose[:3, :3] @ t, atol=1e-9)
    # Twist in the child frame by central differences: the ego drives forward, +z of the optical frame.
    v = odom[2][1].twist.twist.linear
    optical = [pose[:3, 3] + t - pose[:3, :3] @ t for pose in poses]
    expected = poses[2][:3, :3].T @ (optical[3] - optical[1]) / 0.4
    assert np.allclose([v.x, v.y, v.z], expected, atol=1e-6) and v.z > 1.0
    assert all(x.twist.twist.linear.z > 1.0 for _, x in odom)


def test_make_bag_of_a_drive_choice_and_errors(drives, tmp_path, capsys):
    assert make_bag.main([str(drives), "--out", str(tmp_path / "a"), "--no-progress"]) == 1
    err = capsys.readouterr().err.strip()
    assert "2 sequences (0000, 0001)" in err and "--sequence" in err and "\n" not in err
    assert make_bag.main([str(drives), "--out", str(tmp_path / "b"), "--sequence", "0007"]) == 1
    assert "no such sequence" in capsys.readouterr().err
    assert make_bag.main([str(drives), "--out", str(tmp_path / "c"), "--sequence", "0", "--split", "val"]) == 1
    assert "--sequence" in capsys.readouterr().err
    assert not any((tmp_path / n).exists() for n in "abc")
    # --rate wins over the drive's fps; a drive without a poses file gives a bag without odometry.
    (drives / "training" / "poses" / "0000.txt").rename(tmp_path / "poses.txt")
    try:
        assert make_bag.main([str(drives), "--out", str(tmp_path / "d"), "--sequence", "0", "--rate", "20"]) == 0
    finally:
        (tmp_path / "poses.txt").rename(drives / "training" / "poses" / "0000.txt")
    assert "no odometry" in capsys.readouterr().out
    assert set(bags.list_topics(tmp_path / "d")) == {"/camera/camera_info", "/camera/image_raw"}
    assert [m.log_time for m, x in _drive_messages(tmp_path / "d") if isinstance(x, Image)][:2] == [
        make_bag.DEFAULT_START_NS, make_bag.DEFAULT_START_NS + 50_000_000]


def test_make_bag_of_the_only_drive_without_naming_it(tmp_path):
    from rtm3d_core.synth.camera import SyntheticCamera
    from rtm3d_core.synth.sequences import generate_sequences

    generate_sequences(tmp_path / "one", sequences=1, frames=2, seed=1, camera=SyntheticCamera.kitti((160, 48)))
    summary = make_bag.make_bag(tmp_path / "one", tmp_path / "bag")
    assert summary.sequence == "0000" and summary.rate == 10.0 and summary.frames == 2


def test_pose_twists_turning_and_single_frame():
    from rtm3d_ros.drive_odometry import body_twists

    # A yaw about the camera's y axis (down) at 0.5 rad/s while driving 2 m/s along its own z.
    t = np.arange(5) * 0.1
    poses = np.tile(np.eye(4), (5, 1, 1))
    heading = 0.5 * t
    poses[:, 0, 0] = poses[:, 2, 2] = np.cos(heading)
    poses[:, 0, 2], poses[:, 2, 0] = np.sin(heading), -np.sin(heading)
    poses[:, 0, 3], poses[:, 2, 3] = 4.0 * (1.0 - np.cos(heading)), 4.0 * np.sin(heading)  # s / w = 4 m
    linear, angular = body_twists(poses, t)
    assert np.allclose(angular, [[0.0, 0.5, 0.0]] * 5, atol=1e-9)
    assert np.allclose(linear[1:-1, 2], 2.0, atol=0.01) and np.allclose(linear[:, 1], 0.0)
    one = body_twists(poses[:1], t[:1])
    assert not one[0].any() and not one[1].any()
    with pytest.raises(ValueError, match="increase"):
        body_twists(poses, t[::-1])
