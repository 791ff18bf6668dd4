"""rtm3d-replay: detector over a bag -> detection bag, KITTI export, renders, skip report, CLI errors.

One tiny untrained model (resnet18, head width 16, input 320x96) is loaded once per module; at
score threshold 0 it produces boxes, which is all these tests need.
"""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np
import pytest

pytest.importorskip("rosbags")
pytest.importorskip("rclpy")

from rtm3d_msgs.msg import TrackedObject3DArray
from sensor_msgs.msg import Image
from visualization_msgs.msg import MarkerArray
from vision_msgs.msg import Detection2DArray, Detection3DArray

from msg_adapters import image_to_bgr, projection_to_camera_info
from rtm3d_core.kitti import read_label
from rtm3d_core.inference.settings import PipelineSettings
from doubles import WrappedDetector
from rtm3d_core.synth import generate_dataset
from rtm3d_ros import bags, replay
from rtm3d_ros.make_bag import DEFAULT_START_NS, make_bag

SIZE = (320, 96)
P = np.array([[250.0, 0.0, 160.0, 0.0], [0.0, 250.0, 48.0, 0.0], [0.0, 0.0, 1.0, 0.0]])


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory) -> Path:
    from rtm3d_core.cli.checkpoint import main as checkpoint_main

    path = tmp_path_factory.mktemp("model") / "tiny.pt"
    assert checkpoint_main(["init", "--backbone", "resnet18", "--head-width", "16", "--input-size", "320", "96",
                            str(path)]) == 0
    return path


@pytest.fixture(scope="module")
def detector(checkpoint):
    from rtm3d_core.inference.detector import Detector

    return Detector.from_checkpoint(checkpoint, device="cpu")


@pytest.fixture(scope="module")
def dataset(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("synth")
    generate_dataset(root, frames=3, seed=5, image_size=SIZE)
    return root


@pytest.fixture(scope="module", params=bags.STORAGES)
def camera_bag(request, dataset, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp(f"bag_{request.param}") / "camera"
    make_bag(dataset, out, storage=request.param)
    return out


def _read(path: Path):
    with bags.open_bag(path) as reader:
        return [(m, bags.deserialize(m.data, m.msgtype)) for m in bags.read_messages(reader)]


def _image(stamp_ns: int, width: int = SIZE[0], height: int = SIZE[1], data_len=None) -> Image:
    rng = np.random.default_rng(stamp_ns % 1000)
    msg = Image(height=height, width=width, encoding="bgr8", step=3 * width, is_bigendian=0)
    n = height * width * 3 if data_len is None else data_len
    msg.data = rng.integers(0, 255, n, dtype=np.uint8).tobytes()
    msg.header.stamp = bags.ns_to_stamp(stamp_ns)
    msg.header.frame_id = "cam"
    return msg


def _info(stamp_ns: int):
    header = _image(stamp_ns, 1, 1).header
    return projection_to_camera_info(P, SIZE[0], SIZE[1], header)


def _write(path: Path, messages, storage: str = "sqlite3") -> Path:
    """A bag of (log time, topic, message) in the given write order."""
    with bags.BagWriter(path, storage) as writer:
        for _, topic, msg in messages:
            if not writer.has_topic(topic):
                writer.add_topic(topic, f"{type(msg).__module__.split('.')[0]}/msg/{type(msg).__name__}")
        for log_time, topic, msg in messages:
            writer.write(topic, log_time, msg)
    return path


# ------------------------------------------------------------------------------ happy path
def test_replay_outputs_match_the_detector(camera_bag, dataset, detector, tmp_path):
    out, kitti = tmp_path / "out", tmp_path / "pred"
    summary = replay.replay(camera_bag, out, detector=detector, settings=PipelineSettings(score_threshold=0.0),
                            kitti_out=kitti)
    storage = bags.bag_storage(camera_bag)
    assert bags.bag_storage(out) == storage == summary.storage  # default: the input's storage
    assert (summary.frames, summary.processed, summary.skipped) == (3, 3, [])
    assert summary.output_topics == {"detections_3d": "/camera/detections", "detections_2d": "/camera/detections_2d",
                                     "markers": "/camera/markers", "tracks": "/camera/tracks",  # tracking: default on
                                     "tracked_objects": "/camera/tracked_objects"}
    topics = bags.list_topics(out)
    assert {n: (t.msgtype, t.count) for n, t in topics.items()} == {
        "/camera/detections": ("vision_msgs/msg/Detection3DArray", 3),
        "/camera/detections_2d": ("vision_msgs/msg/Detection2DArray", 3),
        "/camera/markers": ("visualization_msgs/msg/MarkerArray", 3),
        "/camera/tracks": ("vision_msgs/msg/Detection3DArray", 3),
        "/camera/tracked_objects": ("rtm3d_msgs/msg/TrackedObject3DArray", 3)}
    inputs = [(m, x) for m, x in _read(camera_bag) if isinstance(x, Image)]
    outputs = _read(out)
    total = 0
    for i, (m_in, image) in enumerate(inputs):
        stamp = DEFAULT_START_NS + i * 100_000_000
        at = [(m, x) for m, x in outputs if m.log_time == m_in.log_time]
        assert m_in.log_time == stamp and len(at) == 5  # 3D, 2D, markers, tracks, tracked objects
        by_topic = {m.topic: x for m, x in at}
        d3, d2, markers = by_topic["/camera/detections"], by_topic["/camera/detections_2d"], by_topic["/camera/markers"]
        assert isinstance(d3, Detection3DArray) and isinstance(d2, Detection2DArray)
        assert isinstance(markers, MarkerArray) and by_topic["/camera/tracks"].header == image.header
        assert by_topic["/camera/tracked_objects"].header == image.header
        for msg in (d3, d2):
            assert msg.header == image.header
        assert all(mk.header == image.header for mk in markers.markers)
        # The same detector, on the same image and P, with the settings the replay ran it with.
        zero = replace(detector.config.decode, center_threshold=0.0)
        dets = detector.detect(image_to_bgr(image), _camera_P(dataset, i), decode=zero)[0]
        assert len(d3.detections) == len(d2.detections) == len(dets) > 0
        total += len(dets)
        preds = read_label(kitti / f"{i:06d}.txt", require_score=True)
        assert len(preds) == len(dets)
        assert np.allclose(preds.score, [d.score for d in dets], atol=1e-4)
        assert np.allclose(preds.location, [d.location for d in dets], atol=0.01)
    assert summary.detections == total
    assert summary.frames_per_second > 0 and "frames/s" in summary.format()


def _camera_P(dataset: Path, index: int) -> np.ndarray:
    from rtm3d_core.kitti import read_calib

    return read_calib(dataset / "training" / "calib" / f"{index:06d}.txt").P2


def test_kitti_export_evaluates(camera_bag, dataset, detector, tmp_path):
    evaluation = pytest.importorskip("rtm3d_core.evaluation.kitti_eval")
    kitti = tmp_path / "pred"
    replay.replay(camera_bag, tmp_path / "out", detector=detector, settings=PipelineSettings(score_threshold=0.5),
                  kitti_out=kitti)
    files = sorted(p.name for p in kitti.iterdir())
    assert files == ["000000.txt", "000001.txt", "000002.txt"]
    result = evaluation.evaluate(dataset / "training" / "label_2", kitti)  # untrained: ~0 AP, but it runs
    assert "strict" in result


def test_kitti_files_named_by_split_ids(dataset, detector, tmp_path):
    (dataset / "ImageSets" / "odd.txt").write_text("2\n1\n")
    bag = tmp_path / "bag"
    make_bag(dataset, bag, split="odd")
    summary = replay.replay(bag, tmp_path / "out", detector=detector, kitti_out=tmp_path / "pred")
    assert sorted(p.name for p in (tmp_path / "pred").iterdir()) == ["000001.txt", "000002.txt"]
    assert "KITTI frame ids" in summary.kitti_names


def test_copy_input_render_and_storage_choice(dataset, detector, tmp_path):
    bag = tmp_path / "bag"
    make_bag(dataset, bag, storage="sqlite3", rate=5.0)
    out, render = tmp_path / "out", tmp_path / "render"
    summary = replay.replay(bag, out, detector=detector, settings=PipelineSettings(score_threshold=0.0),
                            copy_input=True, render=render, storage="mcap")
    assert bags.bag_storage(out) == "mcap"
    assert summary.copied == {"/camera/camera_info": 3, "/camera/image_raw": 3}
    topics = bags.list_topics(out)
    assert topics["/camera/image_raw"].count == 3 and topics["/camera/detections"].count == 3
    original = {(m.topic, m.log_time): m.data for m, _ in _read(bag)}
    copied = {(m.topic, m.log_time): m.data for m, _ in _read(out) if m.topic in summary.copied}
    assert copied == original  # byte-identical copies at the same log times
    stamps = sorted(t for topic, t in original if topic == "/camera/image_raw")
    assert np.diff(stamps).tolist() == [200_000_000, 200_000_000]  # 5 Hz
    pictures = sorted(render.glob("*.png"))
    assert len(pictures) == 3
    picture = cv2.imread(str(pictures[0]))
    assert picture.shape[0] == SIZE[1] and picture.shape[1] > SIZE[0]  # image + bird's-eye view


def test_render_with_labels_draws_the_ground_truth(dataset, detector, tmp_path):
    bag = tmp_path / "bag"
    make_bag(dataset, bag)
    pictures = {}
    for name, labels in (("plain", None), ("labelled", dataset / "training" / "label_2")):
        render = tmp_path / name
        replay.replay(bag, tmp_path / f"out_{name}", detector=detector, render=render, labels=labels)
        pictures[name] = [cv2.imread(str(p)).astype(int) for p in sorted(render.glob("*.png"))]
        assert len(pictures[name]) == 3
    # Same detector, same frames: what the labelled pictures add is the ground truth, drawn white.
    brighter = sum(int(((a - b).sum(axis=2) > 60).sum()) for a, b in zip(pictures["labelled"], pictures["plain"]))
    darker = sum(int(((a - b).sum(axis=2) < -60).sum()) for a, b in zip(pictures["labelled"], pictures["plain"]))
    assert brighter > 100 and brighter > 5 * darker
    with pytest.raises(replay.ReplayError, match="not a folder"):
        replay.replay(bag, tmp_path / "out_bad", detector=detector, render=tmp_path / "r", labels=tmp_path / "none")


# ------------------------------------------------------------------------------ skipped frames
def test_skipped_frames_are_reported_with_reasons(detector, tmp_path):
    t = 5_000_000_000
    bag = _write(tmp_path / "bag", [
        (t + 1, "/cam/image_raw", _image(t + 1)),  # before any camera info
        (t + 2, "/cam/camera_info", _info(t + 2)),
        (t + 3, "/cam/image_raw", _image(t + 3)),  # fine
        (t + 4, "/cam/image_raw", _image(t + 4, data_len=100)),  # data shorter than step * height
        (t + 5, "/cam/image_raw", _image(t + 5, width=160, height=48)),  # not the camera's size
        (t + 6, "/cam/image_raw", _image(t + 6)),  # fine
    ])
    kitti = tmp_path / "pred"
    summary = replay.replay(bag, tmp_path / "out", detector=detector, settings=PipelineSettings(score_threshold=0.0),
                            kitti_out=kitti)
    assert (summary.frames, summary.processed) == (5, 2)
    assert [(s.index, s.log_time, s.reason) for s in summary.skipped] == [
        (0, t + 1, "no_camera_info"), (2, t + 4, "bad_image"), (3, t + 5, "size_mismatch")]
    assert summary.skip_counts() == {"no_camera_info": 1, "bad_image": 1, "size_mismatch": 1}
    text = summary.format()
    assert "skipped 3 frames" in text and "frame 3" in text and "160x48" in text
    out = bags.list_topics(tmp_path / "out")
    assert out["/cam/detections"].count == 2
    assert [m.log_time for m, _ in _read(tmp_path / "out") if m.topic == "/cam/detections"] == [t + 3, t + 6]
    # Every image has a KITTI file; the skipped ones are empty.
    assert sorted(p.name for p in kitti.iterdir()) == [f"{i:06d}.txt" for i in range(5)]
    assert len(read_label(kitti / "000000.txt")) == 0 and len(read_label(kitti / "000001.txt")) > 0


def test_undecodable_cdr_and_simultaneous_camera_info(detector, tmp_path):
    t = 7_000_000_000
    bag = tmp_path / "bag"
    with bags.BagWriter(bag) as writer:
        writer.add_topic("/cam/image_raw", "sensor_msgs/msg/Image")
        writer.add_topic("/cam/camera_info", "sensor_msgs/msg/CameraInfo")
        # Image logged before its camera info at the same log time: still paired.
        writer.write("/cam/image_raw", t, _image(t))
        writer.write("/cam/camera_info", t, _info(t))
        writer.write("/cam/image_raw", t + 1, b"\x00\x01\x00\x00\x05")  # truncated CDR
    summary = replay.replay(bag, tmp_path / "out", detector=detector)
    assert summary.processed == 1
    assert [(s.index, s.reason) for s in summary.skipped] == [(1, "bad_image")]
    assert "cannot deserialize" in summary.skipped[0].detail


# ------------------------------------------------------------------------------ topic choice / CLI
def test_topic_choice(detector, tmp_path):
    t = 1_000
    both = _write(tmp_path / "two", [
        (t, "/a/camera_info", _info(t)), (t, "/b/camera_info", _info(t)),
        (t, "/a/image_raw", _image(t)), (t, "/b/image_raw", _image(t))])
    with pytest.raises(replay.ReplayError, match=r"several image topics.*--image-topic: /a/image_raw \["):
        replay.replay(both, tmp_path / "o1", detector=detector)
    # With the image chosen, its sibling camera_info is the natural pair.
    summary = replay.replay(both, tmp_path / "o2", detector=detector, image_topic="/b/image_raw")
    assert summary.camera_info_topic == "/b/camera_info" and summary.output_topics["markers"] == "/b/markers"
    with pytest.raises(replay.ReplayError, match="--image-topic /b/camera_info is sensor_msgs/msg/CameraInfo"):
        replay.replay(both, tmp_path / "o3", detector=detector, image_topic="/b/camera_info")
    assert replay.output_namespace("/cam/front/image_raw/compressed") == "/cam/front"
    assert replay.output_namespace("/image") == ""


def test_cli_errors_are_one_line(detector, checkpoint, tmp_path, capsys):
    t = 1_000
    no_images = _write(tmp_path / "noimg", [(t, "/cam/camera_info", _info(t))])
    good = _write(tmp_path / "good", [(t, "/cam/camera_info", _info(t)), (t, "/cam/image_raw", _image(t))])
    (tmp_path / "exists").mkdir()
    (tmp_path / "exists" / "metadata.yaml").write_text("")
    junk = tmp_path / "junk.pt"
    junk.write_bytes(b"not a checkpoint")
    cases = [
        ([str(tmp_path / "missing"), "--out", str(tmp_path / "o")], ["missing", "no such bag"]),
        ([str(no_images), "--out", str(tmp_path / "o")], ["no image topic", "/cam/camera_info [sensor_msgs"]),
        ([str(good), "--out", str(tmp_path / "exists"), "--checkpoint", str(checkpoint)],
         ["exists", "--overwrite"]),
        ([str(good), "--out", str(tmp_path / "o"), "--checkpoint", str(junk)], ["junk.pt"]),
        ([str(good), "--out", str(tmp_path / "o"), "--checkpoint", str(checkpoint), "--score-threshold", "3"],
         ["score-threshold"]),
    ]
    for argv, words in cases:
        assert replay.main(argv + ["--no-progress"]) == 1, argv
        err = capsys.readouterr().err.strip()
        assert err.startswith("rtm3d-replay: error:") and "\n" not in err, err
        for word in words:
            assert word in err, (word, err)
    assert not (tmp_path / "o").exists()
    assert replay.main([str(good), "--out", str(tmp_path / "ok"), "--checkpoint", str(checkpoint),
                        "--score-threshold", "0", "--no-progress"]) == 0
    assert "processed 1 frames" in capsys.readouterr().out


def test_missing_demo_model_message(tmp_path, capsys):
    from rtm3d_ros.params import default_checkpoint

    if default_checkpoint():
        pytest.skip("the demo model is installed")
    t = 1_000
    good = _write(tmp_path / "good", [(t, "/cam/camera_info", _info(t)), (t, "/cam/image_raw", _image(t))])
    assert replay.main([str(good), "--out", str(tmp_path / "o"), "--no-progress"]) == 1
    assert "no checkpoint given and the demo model" in capsys.readouterr().err


def test_compressed_images(detector, tmp_path):
    from sensor_msgs.msg import CompressedImage

    t = 3_000
    raw = _image(t)
    ok, png = cv2.imencode(".png", np.frombuffer(bytes(raw.data), np.uint8).reshape(SIZE[1], SIZE[0], 3))
    compressed = CompressedImage(header=raw.header, format="bgr8; png compressed bgr8", data=png.tobytes())
    bag = _write(tmp_path / "bag", [(t, "/cam/camera_info", _info(t)), (t, "/cam/image_raw/compressed", compressed)],
                 storage="mcap")
    summary = replay.replay(bag, tmp_path / "out", detector=detector, settings=PipelineSettings(score_threshold=0.0))
    assert summary.image_topic == "/cam/image_raw/compressed" and summary.processed == 1
    assert summary.output_topics["detections_3d"] == "/cam/detections"
    [(_, d3)] = [(m, x) for m, x in _read(tmp_path / "out") if m.topic == "/cam/detections"]
    assert d3.header == raw.header and len(d3.detections) > 0


def test_interrupt_leaves_a_valid_bag(camera_bag, detector, tmp_path):
    class StopsOnSecondFrame(WrappedDetector):  # Ctrl-C arriving while the second image is in the detector
        def __init__(self, inner):
            super().__init__(inner)
            self.calls = 0

        def detect(self, image, P, decode=None):
            self.calls += 1
            if self.calls == 2:
                raise KeyboardInterrupt
            return self.inner.detect(image, P, decode)

    out = tmp_path / "out"
    summary = replay.replay(camera_bag, out, detector=StopsOnSecondFrame(detector))
    assert summary.interrupted and summary.processed == 1 and "INTERRUPTED" in summary.format()
    assert bags.list_topics(out)["/camera/detections"].count == 1  # closed: metadata.yaml written


def _replay_command():
    exe = Path(sys.executable).with_name("rtm3d-replay")
    return [str(exe)] if exe.exists() else [sys.executable, "-m", "rtm3d_ros.replay"]


@pytest.mark.parametrize("storage,signum", [("sqlite3", signal.SIGTERM), ("mcap", signal.SIGTERM),
                                            ("mcap", signal.SIGHUP)])
def test_sigterm_and_sighup_leave_a_valid_bag_like_sigint(storage, signum, checkpoint, detector, tmp_path):
    # `timeout N rtm3d-replay ...` sends SIGTERM, a closed terminal SIGHUP: each must end like
    # Ctrl-C, with a closed bag holding every frame processed so far and the KITTI files kept.
    t, n = 9_000_000_000, 600  # enough frames that the signal lands mid-run even on a fast runtime
    bag = _write(tmp_path / "bag", [(t, "/cam/camera_info", _info(t))]
                 + [(t + i + 1, "/cam/image_raw", _image(t + i + 1)) for i in range(n)], storage=storage)
    out, kitti = tmp_path / "out", tmp_path / "pred"
    env = dict(os.environ, OMP_NUM_THREADS="1")
    proc = subprocess.Popen(_replay_command() + [str(bag), "--out", str(out), "--checkpoint", str(checkpoint),
                                                 "--kitti-out", str(kitti), "--score-threshold", "0", "--no-progress"],
                            env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            # an ignored signal stays ignored (nohup): give the child the default
                            preexec_fn=lambda: signal.signal(signum, signal.SIG_DFL))
    deadline = time.monotonic() + 120
    while not (kitti.is_dir() and len(list(kitti.iterdir())) >= 3):
        assert proc.poll() is None and time.monotonic() < deadline, proc.communicate()
        time.sleep(0.02)
    proc.send_signal(signum)
    stdout, stderr = proc.communicate(timeout=60)
    assert proc.returncode == 128 + signum, (stdout, stderr)
    assert "Traceback" not in stderr, stderr
    assert f"INTERRUPTED by {signal.Signals(signum).name}" in stdout, stdout
    topics = bags.list_topics(out)  # metadata.yaml written: rosbags opens it
    written = topics["/cam/detections"].count
    assert 0 < written < n and topics["/cam/markers"].count == written
    written_types = (Detection3DArray, Detection2DArray, MarkerArray, TrackedObject3DArray)
    assert all(isinstance(x, written_types) for _, x in _read(out))
    assert not [p.name for p in out.iterdir() if p.name.endswith(("-journal", "-wal"))]
    assert len(list(kitti.iterdir())) >= written
    assert f"processed {written} frames" in stdout
    # The interrupted run's folder is a bag like any other for --overwrite.
    small = _write(tmp_path / "small", [(t, "/cam/camera_info", _info(t)), (t, "/cam/image_raw", _image(t))])
    assert replay.main([str(small), "--out", str(out), "--overwrite", "--checkpoint", str(checkpoint),
                        "--no-progress"]) == 0
    assert bags.list_topics(out)["/cam/detections"].count == 1


def test_backend_option_loads_onnx_and_refuses_a_mismatch(checkpoint, tmp_path):
    from rtm3d_core.cli.export import main as export_main

    onnx_file = tmp_path / "model.onnx"
    assert export_main([str(checkpoint), str(onnx_file)]) == 0
    load = replay._load_detector
    assert load(PipelineSettings(checkpoint=str(onnx_file))).backend == "onnxruntime"  # auto: by extension
    assert load(PipelineSettings(checkpoint=str(checkpoint), backend="onnxruntime")).backend == "onnxruntime"
    with pytest.raises(replay.ReplayError, match="backend torch needs a .pt"):
        load(PipelineSettings(checkpoint=str(onnx_file), backend="torch"))
    assert replay.build_parser().parse_args(["in", "--out", "o", "--backend", "onnxruntime"]).backend == "onnxruntime"


def test_a_bag_where_nothing_could_be_processed_exits_non_zero(checkpoint, tmp_path, capsys):
    """CameraInfo only after every image: today's main processed 0 of 3 frames and exited 0."""
    t = 7_000_000_000
    bag = _write(tmp_path / "late_info", [(t + i, "/cam/image_raw", _image(t + i)) for i in range(3)]
                 + [(t + 9, "/cam/camera_info", _info(t + 9))])
    status = replay.main([str(bag), "--out", str(tmp_path / "out"), "--checkpoint", str(checkpoint), "--no-progress"])
    err = capsys.readouterr().err
    assert status == 1
    assert "none of the 3 images could be processed (3 no_camera_info)" in err


# ------------------------------------------------------------------------------ tracking
@pytest.fixture(scope="module")
def drive_bag(tmp_path_factory):
    """A 10-frame drive (rtm3d-synth --sequences, 320x96) and its bag (rtm3d-make-bag --sequence 0)."""
    from rtm3d_core.synth.camera import SyntheticCamera
    from rtm3d_core.synth.sequences import generate_sequences

    root = tmp_path_factory.mktemp("drive")
    generate_sequences(root / "drive", sequences=1, frames=10, seed=11, camera=SyntheticCamera.kitti(SIZE))
    make_bag(root / "drive", root / "bag", sequence="0")
    return root / "drive", root / "bag"


def test_replay_with_tracking_writes_tracks_and_kitti_tracking_results(drive_bag, tmp_path):
    from doubles import TruthDetector
    from msg_adapters import optical_frame_offset
    from rtm3d_core.kitti import read_tracking_calib, read_tracking_label
    from rtm3d_core.kitti.tracking import read_tracking_results

    drive, bag = drive_bag
    truth = TruthDetector(drive)
    summary = replay.replay(bag, tmp_path / "out", detector=truth, settings=PipelineSettings(tracking=True),
                            tracking_results=tmp_path / "results")
    assert truth.frames_seen == list(range(10)) and truth.unknown == 0
    assert summary.output_topics["tracks"] == "/camera/tracks"
    # the drive's odometry (rtm3d-make-bag's /odom, the bag's only one) went to the tracker, every message taken
    assert (summary.odometry_topic, summary.odometry_messages, summary.odometry_rejected) == ("/odom", 10, [])
    assert "ego poses from /odom (10 messages)" in summary.format()
    assert bags.list_topics(tmp_path / "out")["/camera/tracks"].msgtype == "vision_msgs/msg/Detection3DArray"
    arrays = [x for m, x in _read(tmp_path / "out") if m.topic == "/camera/tracks"]
    assert len(arrays) == 10 and arrays[0].detections == [] and arrays[-1].detections  # confirmed from the 3rd hit
    assert summary.track_boxes == sum(len(a.detections) for a in arrays) > 0
    assert summary.tracking_results == str(tmp_path / "results" / "0000.txt") and "tracking:" in summary.format()
    rows = read_tracking_results(tmp_path / "results" / "0000.txt")
    assert len(rows) == summary.track_boxes and rows.objects.score is not None
    assert all(len(line.split()) == 18 for line in (tmp_path / "results" / "0000.txt").read_text().splitlines())
    # The rows are the tracks arrays' boxes (same ids per frame) moved from the image's optical frame
    # (the messages') to the labels' camera 0 (P2's offset t undone), bottom-face centres.
    calib = read_tracking_calib(drive / "training" / "calib" / "0000.txt")
    t = optical_frame_offset(calib.P2)
    for frame, array in enumerate(arrays):
        at = rows[rows.frame == frame]
        assert sorted(at.track_id.tolist()) == sorted(int(d.id) for d in array.detections)
        for d in array.detections:
            row = at.objects[at.track_id == int(d.id)]
            c, size = d.bbox.center.position, d.bbox.size
            assert np.allclose(row.location[0], [c.x - t[0], c.y - t[1] + size.y / 2, c.z - t[2]], atol=2e-6)
    labels = read_tracking_label(drive / "training" / "label_02" / "0000.txt")
    for i in range(len(rows)):  # each track is on a labelled road user (the filter lags a little)
        at = labels.at_frame(int(rows.frame[i]))
        assert np.linalg.norm(at.objects.location - rows.objects.location[i], axis=1).min() < 1.5
    assert np.isfinite(rows.objects.bbox).all() and (rows.objects.bbox[:, 2] > rows.objects.bbox[:, 0]).all()


def test_replay_without_tracking_writes_no_tracks(drive_bag, tmp_path, capsys):
    from doubles import TruthDetector

    drive, bag = drive_bag
    summary = replay.replay(bag, tmp_path / "out", detector=TruthDetector(drive),
                            settings=PipelineSettings(tracking=False))
    assert "tracks" not in summary.output_topics and "/camera/tracks" not in bags.list_topics(tmp_path / "out")
    assert "tracking:" not in summary.format() and summary.odometry_topic == ""  # odometry is the tracker's
    with pytest.raises(replay.ReplayError, match="--odom-topic /nope is not in the bag"):
        replay.replay(bag, tmp_path / "out4", detector=TruthDetector(drive),
                      settings=PipelineSettings(tracking=True, odom_topic="/nope"))
    with pytest.raises(replay.ReplayError, match="--no-tracking"):
        replay.replay(bag, tmp_path / "out2", detector=TruthDetector(drive), tracking_results=tmp_path / "r",
                      settings=PipelineSettings(tracking=False))
    assert not (tmp_path / "out2").exists() and not (tmp_path / "r").exists()
    # The command line: --tracking from the options (or the parameters file), the file named by the sequence.
    assert replay.main([str(bag), "--out", str(tmp_path / "out3"), "--no-tracking", "--tracking-results",
                        str(tmp_path / "r")]) == 1
    assert "--no-tracking" in capsys.readouterr().err
