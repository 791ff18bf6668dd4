"""Which frames get the far-field pass (rtm3d_core.inference.far_field_schedule) and the Detector's
per-call far-field decision."""
from dataclasses import dataclass, replace

import numpy as np
import pytest

from rtm3d_core.core.config import ConfigError
from rtm3d_core.core.detection import Detection
from rtm3d_core.core.geometry import projected_box2d
from rtm3d_core.inference.detector import Detector
from rtm3d_core.core.preprocess import fit_transform
from rtm3d_core.inference.far_field import FarFieldConfig, FarFieldDecision, far_field_transform, view_box
from rtm3d_core.inference.far_field_schedule import FarFieldSchedule, FarFieldScheduler, predict_boxes
from rtm3d_core.inference.frame_context import FrameContext

P = np.array([[721.5, 0.0, 609.6, 44.9], [0.0, 721.5, 172.9, 0.2], [0.0, 0.0, 1.0, 0.003]])
VIEW = view_box(far_field_transform(fit_transform((1242, 375), (640, 192)), P[:2, 2], 2.0))  # KITTI's camera
A, R, S = FarFieldDecision.AUTO, FarFieldDecision.RUN, FarFieldDecision.SKIP


@dataclass
class FakeTrack:
    box: Detection
    velocity: np.ndarray


def _car(x: float, z: float) -> Detection:
    loc, dims = np.array([x, 1.65, z]), np.array([1.5, 1.6, 3.9])
    return Detection("Car", 0.9, projected_box2d(P, loc[None], dims[None], 0.0)[0], loc, dims, 0.0, 0.0)


def _decisions(schedule: FarFieldSchedule, frames: int = 7, predicted=()):
    scheduler = FarFieldScheduler(schedule)
    return [scheduler.decide(k, predicted, VIEW) for k in range(frames)]


def test_every_and_every_k_give_their_run_and_skip_sequences():
    assert _decisions(FarFieldSchedule("every")) == [A] * 7
    assert _decisions(FarFieldSchedule("every_k", 3)) == [A, S, S, A, S, S, A]
    assert _decisions(FarFieldSchedule("every_k", 1)) == [A] * 7


def test_tracks_runs_for_a_far_track_and_leaves_near_ones_to_the_first_pass():
    far, near = _car(0.5, 40.0), _car(0.5, 12.0)
    assert _decisions(FarFieldSchedule("tracks", 5), predicted=[near, far]) == [R] * 7
    # all near: the periodic look on every 5th frame, the first pass's own candidates between
    assert _decisions(FarFieldSchedule("tracks", 5), predicted=[near]) == [R, A, A, A, A, R, A]
    assert _decisions(FarFieldSchedule("tracks", 5, near_pass=False), predicted=[near]) == [R, S, S, S, S, R, S]
    # far but outside the view, or of a class the pass does not take: not a reason to run
    aside = _car(-25.0, 40.0)
    assert _decisions(FarFieldSchedule("tracks", 5, near_pass=False), 3, predicted=[aside]) == [R, S, S]
    quiet = FarFieldSchedule("tracks", 5, near_pass=False)
    ped_only = FarFieldScheduler(quiet, FarFieldConfig(classes=("Pedestrian",)))
    assert ped_only.decide(1, [far], VIEW) is S
    # no view (the pass is off): no track can be placed in it
    assert FarFieldScheduler(FarFieldSchedule("tracks", 5, near_pass=False)).decide(1, [far], None) is S
    scheduler = FarFieldScheduler(FarFieldSchedule("tracks", 5))
    for k in range(6):
        scheduler.decide(k, [far] if k < 2 else [near], VIEW)
    assert scheduler.counts == {"run": 3, "auto": 3}


def test_predicted_boxes_follow_the_velocity_and_the_ego_motion():
    track = FakeTrack(_car(0.0, 30.0), np.array([1.0, 0.0, -5.0]))
    (moved,) = predict_boxes([track], 0.1, P)
    assert np.allclose(moved.location, [0.1, 1.65, 29.5])
    assert np.allclose(moved.box2d, projected_box2d(P, moved.location[None], moved.dimensions[None], 0.0)[0])
    ahead = np.eye(4)
    ahead[2, 3] = -1.0  # the ego drove 1 m forward: everything is 1 m closer in the next camera frame
    (seen,) = predict_boxes([track], 0.1, P, ahead)
    assert np.allclose(seen.location, [0.1, 1.65, 28.5]) and track.box.location[2] == 30.0  # input untouched
    # a far track that will have come close is no reason to run
    closing = FakeTrack(_car(0.0, 21.0), np.array([0.0, 0.0, -20.0]))
    scheduler = FarFieldScheduler(FarFieldSchedule("tracks", 5, near_pass=False))
    assert scheduler.decide(1, [closing.box], VIEW) is R and scheduler.decide(1, predict_boxes([closing], 0.1, P),
                                                                              VIEW) is S


def test_bad_schedules_and_decisions_are_clear_errors():
    with pytest.raises(ConfigError, match="every, every_k, tracks"):
        FarFieldSchedule("sometimes")
    with pytest.raises(ConfigError, match="k must be"):
        FarFieldSchedule("every_k", 0)
    with pytest.raises(ValueError, match="frame_index"):
        FarFieldScheduler().decide(-1)
    with pytest.raises(ConfigError, match="auto, run, skip"):
        FrameContext(far_field="maybe")
    assert FrameContext(far_field="RUN").far_field is R


def test_the_detector_follows_the_frames_far_field_decision(tiny_checkpoint, P2):
    det = Detector.from_checkpoint(tiny_checkpoint, precision="fp32")
    img = np.random.default_rng(0).integers(0, 255, (375, 1242, 3), dtype=np.uint8)
    view = det.far_field_view((1242, 375), P2)
    assert view is not None and 0 <= view[0] < view[2] <= 1242 and 0 <= view[1] < view[3] <= 375
    # untrained at the paper's thresholds: no boxes, so AUTO finds no far candidate; RUN runs it anyway
    dets, timing = det.detect(img, P2)
    assert dets == [] and timing["far_field"] == 0.0
    _, timing = det.detect(img, P2, context=FrameContext(far_field=R))
    assert timing["far_field"] > 0.0
    # at threshold 0 every peak is a box: AUTO runs it (as without a context), SKIP does not
    decode = replace(det.config.decode, center_threshold=0.0, vertex_threshold=0.0)
    auto, t_auto = det.detect(img, P2, decode=decode, context=FrameContext(far_field=A))
    plain, t_plain = det.detect(img, P2, decode=decode)
    one, t_skip = det.detect(img, P2, decode=decode, context=FrameContext(far_field=S))
    assert (t_auto["far_field"] > 0) == (t_plain["far_field"] > 0) and t_skip["far_field"] == 0.0
    assert [d.location.tolist() for d in auto] == [d.location.tolist() for d in plain]
    det.far_field = FarFieldConfig(zoom=0)
    assert det.far_field_view((1242, 375), P2) is None
    assert det.detect(img, P2, context=FrameContext(far_field=R))[1]["far_field"] == 0.0  # the pass is off
    with pytest.raises(TypeError, match="FrameContext"):
        det.detect(img, P2, context={"far_field": "run"})
