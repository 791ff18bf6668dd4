"""The README's main job end to end (coherent synthetic drive -> bag with odometry -> replay with tracking ->
KITTI and tracking scores, track pictures and a video) at toy size."""
import json

import cv2
import pytest

from rtm3d_ros.demo import main as demo_main
from conftest import make_tiny_checkpoint


@pytest.mark.slow
def test_demo_runs_end_to_end(tmp_path, capsys):
    ckpt = make_tiny_checkpoint(tmp_path / "m.pt")
    out = tmp_path / "demo"
    assert demo_main(["--out", str(out), "--frames", "3", "--checkpoint", str(ckpt), "--quiet"]) == 0
    report = json.loads((out / "summary.json").read_text())
    assert report["frames"] == 3 and report["processed"] == 3 and report["skipped"] == 0 and report["fps"] == 10.0
    assert len(list((out / "predictions").glob("*.txt"))) == 3 and len(list((out / "render").glob("*.png"))) == 3
    assert (out / "detections_bag" / "metadata.yaml").is_file()
    # One drive, its bag with odometry, its tracks on the replayed bag and in a KITTI tracking result file.
    assert sorted(p.name for p in (out / "synth" / "training" / "image_02").iterdir()) == ["0000"]
    from rtm3d_ros import bags

    assert "/odom" in bags.list_topics(out / "drive_bag")
    assert "/camera/tracks" in bags.list_topics(out / "detections_bag")
    assert (out / "tracking" / "0000.txt").is_file()
    assert len(list((out / "tracks").glob("*.png"))) == 3
    video = cv2.VideoCapture(str(out / "demo.mp4"))
    try:
        assert video.isOpened() and int(video.get(cv2.CAP_PROP_FRAME_COUNT)) == 3
        ok, frame = video.read()
        assert ok and frame.shape[1] > frame.shape[0] > 0  # camera picture with the bird's-eye view beside it
    finally:
        video.release()
    assert report["outputs"]["video"] == str(out / "demo.mp4")
    printed = capsys.readouterr().out
    assert "Car moderate (R40)" in printed
    assert (out / "tracking_evaluation.txt").is_file() and "Car tracking: HOTA" in printed
    assert set(report["tracking_car"]) == {"HOTA", "MOTA", "IDF1", "IDSW"}


def test_demo_without_model_is_one_line(tmp_path, capsys):
    assert demo_main(["--out", str(tmp_path / "d"), "--frames", "1", "--checkpoint", str(tmp_path / "no.pt"),
                      "--quiet"]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "no.pt" in err[0]
