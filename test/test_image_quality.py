"""The image-quality monitor: frames with nothing to see are flagged, street frames never are."""
import cv2
import numpy as np
import pytest

from conftest import KITTI_SAMPLE
from rtm3d_core.inference.image_quality import QualityThresholds, assess
from rtm3d_core.synth.dataset import frame_rng, render_frame


@pytest.fixture(scope="module")
def street():
    return [render_frame(frame_rng(77, i)).image_left for i in range(12)]


def test_street_frames_and_half_exposure_pass(street):
    for image in street:
        assert assess(image).ok, assess(image)
        assert assess((image * 0.5).astype(np.uint8)).ok  # half exposure: the network must cope
        assert assess(np.clip(image * 1.5, 0, 255).astype(np.uint8)).ok


@pytest.mark.parametrize("factor", [0.0, 0.02, 0.05, 0.10])
def test_darkened_frames_are_too_dark(street, factor):
    for image in street:
        q = assess((image * factor).astype(np.uint8))
        assert q.problem == "too dark" and q.message.startswith("image too dark: mean brightness")


def test_uniform_covered_and_saturated_frames(street):
    assert assess(np.full((375, 1242, 3), 128, np.uint8)).problem == "low contrast"
    assert assess(np.full((375, 1242, 3), 252, np.uint8)).problem in ("low contrast", "over-exposed")
    bright = np.clip(street[0].astype(np.int32) + 200, 0, 255).astype(np.uint8)
    assert assess(bright).problem == "over-exposed"
    covered = street[0].copy()
    covered[180:] = 0
    q = assess(covered)
    assert q.problem == "covered" and 0.5 < q.black_share < 0.55
    grey = cv2.cvtColor(street[0], cv2.COLOR_BGR2GRAY)
    assert assess(grey).ok  # mono images too
    assert not assess(np.zeros((375, 1242, 3), np.uint8), QualityThresholds(dark_mean=0, min_contrast=0)).ok


def test_real_kitti_frames_pass():
    folder = KITTI_SAMPLE / "training" / "image_2"
    if not folder.is_dir():
        pytest.skip(f"KITTI sample not found at {KITTI_SAMPLE}")
    for path in sorted(folder.glob("*.png")):
        assert assess(cv2.imread(str(path))).ok, path
