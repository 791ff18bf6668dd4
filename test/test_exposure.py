"""Exposure normalisation (rtm3d_core.inference.exposure): frames outside the training range mapped back, frames
inside untouched, and the setting that turns it off."""
from __future__ import annotations

import numpy as np
import pytest

from rtm3d_core.inference.exposure import ExposureReference, luma_statistics, measure_reference, normalize_exposure
from rtm3d_core.synth.dataset import frame_rng, render_frame


@pytest.fixture(scope="module")
def frames():
    return [render_frame(frame_rng(909, i)).image_left for i in range(6)]


@pytest.fixture(scope="module")
def reference(frames):
    return measure_reference(frames)


def test_a_frame_inside_the_training_range_is_left_exactly_as_it_is(frames, reference):
    for image in frames:
        out, gain = normalize_exposure(image, reference)
        assert gain == 1.0 and out is image
    assert normalize_exposure(frames[0], None) == (frames[0], 1.0)  # no statistics recorded: nothing changes


@pytest.mark.parametrize("corrupt", [
    lambda f: (f * 0.5).astype(np.uint8),  # half exposure
    lambda f: ((f.astype(np.float32) - f.reshape(-1, 3).mean(0)) * 0.5 + f.reshape(-1, 3).mean(0)).astype(np.uint8),
])
def test_half_exposure_and_half_contrast_are_mapped_back(frames, reference, corrupt):
    image = frames[0]
    out, gain = normalize_exposure(corrupt(image), reference)
    assert 1.5 < gain < 2.5
    mean, std = luma_statistics(out)
    assert mean == pytest.approx(reference.mean, abs=2.0) and std == pytest.approx(reference.std, abs=2.0)
    # the mapped frame is the original's brightness and contrast moved to the reference: close to it
    assert np.abs(out.astype(np.int16) - image.astype(np.int16)).mean() < 25


def test_the_gain_is_capped_and_the_reference_round_trips(reference):
    dark = np.random.default_rng(0).integers(0, 8, (96, 320, 3)).astype(np.uint8)  # spread ~2, far below
    _, gain = normalize_exposure(dark, reference)
    assert gain == pytest.approx(4.0)
    assert ExposureReference.from_extra({"image_statistics": reference.to_dict()}) == reference
    assert ExposureReference.from_extra({}) is None


def test_the_setting_turns_it_off_on_a_detector(tmp_path, frames, reference):
    from conftest import make_tiny_checkpoint
    from rtm3d_core.deploy.checkpoint import read_checkpoint, write_payload
    from rtm3d_core.inference.detector import Detector
    from rtm3d_core.inference.settings import PipelineSettings

    path = make_tiny_checkpoint(tmp_path / "tiny.pt")
    data = read_checkpoint(path)
    data["extra"] = {**(data.get("extra") or {}), "image_statistics": reference.to_dict()}
    write_payload(path, data)
    detector = Detector.from_checkpoint(path)
    assert detector.exposure == reference
    half = (frames[0] * 0.5).astype(np.uint8)
    P = np.array([[721.5, 0, 609.6, 44.9], [0, 721.5, 172.9, 0.2], [0, 0, 1, 0.003]])
    assert detector.detect(half, P)[1]["exposure_gain"] > 1.5
    lines = detector.configure(PipelineSettings(exposure_normalization=False))
    assert "exposure normalisation off" in lines and detector.exposure is None
    assert detector.detect(half, P)[1]["exposure_gain"] == 1.0
