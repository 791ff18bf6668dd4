"""The ground plane filtered over frames (rtm3d_core.solver.ground_filter) and the Detector's per-call
ground prior."""
import math
from dataclasses import replace

import numpy as np
import pytest

from rtm3d_core.inference.detector import Detector
from rtm3d_core.inference.frame_context import FrameContext
from rtm3d_core.solver.ground import GroundEstimate, GroundPrior, estimate_ground
from rtm3d_core.solver.ground_filter import GroundFilter, GroundFilterConfig

PRIOR = GroundPrior(1.65, 0.04)
SIGMA = 0.045  # one object's spread around its image's ground (the demo model's, per class)
STILL = GroundFilterConfig(height_drift=0.003, pitch_drift=0.0003, measurement_scale=1.0)  # independent errors


def _estimate(rng, n: int, height: float = 1.72, pitch: float = 0.0, prior: GroundPrior = PRIOR) -> GroundEstimate:
    """An image's estimate from ``n`` objects on the plane y = height - pitch * z, each off by SIGMA."""
    z = rng.uniform(8.0, 45.0, n)
    y = height - pitch * z + rng.normal(0.0, SIGMA, n)
    return estimate_ground(y, np.full(n, SIGMA ** 2), prior.height, prior.sigma, depth=z)


def _run(f: GroundFilter, estimates, dt: float = 0.1, start: float = 0.0):
    for k, e in enumerate(estimates):
        f.predict(start + k * dt)
        f.update(e)


def test_noisy_estimates_of_a_constant_plane_converge_on_it():
    rng = np.random.default_rng(1)
    f = GroundFilter(PRIOR, STILL)
    _run(f, [_estimate(rng, 4) for _ in range(60)])
    single = _estimate(rng, 4)
    assert abs(f.height - 1.72) < 0.01, f.height  # the prior (1.65) is forgotten
    assert f.plane_at(20.0).sigma < 0.5 * single.sigma  # many frames know more than one
    errors = [abs(_estimate(rng, 4).height - 1.72) for _ in range(200)]
    assert abs(f.plane_at(f.depth).height - 1.72) < np.median(errors) * 2


def test_a_tilted_road_gives_the_pitch():
    rng = np.random.default_rng(2)
    f = GroundFilter(PRIOR, STILL)
    _run(f, [_estimate(rng, 6, height=1.65, pitch=0.004) for _ in range(80)])
    assert f.pitch == pytest.approx(0.004, abs=0.0015) and f.height == pytest.approx(1.65, abs=0.02)


def test_a_frame_without_objects_leaves_the_plane_where_it_was():
    rng = np.random.default_rng(3)
    f = GroundFilter(PRIOR)
    _run(f, [_estimate(rng, 5) for _ in range(20)])
    state = f.state.copy()
    predicted = f.predict(2.0)
    assert np.array_equal(f.state, state)  # no pose: the prediction only widens it
    empty = estimate_ground(np.zeros(0), np.zeros(0), predicted.height, predicted.sigma)
    for nothing in (None, empty):
        after = f.update(nothing)
        assert np.array_equal(f.state, state) and after.height == predicted.height


def test_one_object_moves_it_little_and_many_move_it_more():
    moved, gain = {}, {}
    for n in (1, 10):
        rng = np.random.default_rng(4)
        f = GroundFilter(PRIOR)
        _run(f, [_estimate(rng, 5) for _ in range(30)])
        f.predict(3.0)
        before = f.plane_at(20.0)
        y = np.full(n, before.height + 0.10)  # objects 10 cm below where the plane was, 20 m ahead
        f.update(estimate_ground(y, np.full(n, SIGMA ** 2), before.height, before.sigma, depth=np.full(n, 20.0)))
        moved[n] = f.plane_at(20.0).height - before.height
        noise = SIGMA ** 2 * f.config.measurement_scale / n  # what the filter takes the objects' mean to be off by
        gain[n] = before.sigma ** 2 / (before.sigma ** 2 + noise)  # the Kalman gain at 20 m
    assert moved[1] == pytest.approx(0.10 * gain[1], rel=1e-6) and moved[1] < 0.05  # its variance weighs it
    assert moved[10] == pytest.approx(0.10 * gain[10], rel=1e-6) and moved[10] > 2 * moved[1]


def test_a_time_jump_resets_to_the_prior():
    rng = np.random.default_rng(5)
    for jump in (-0.5, 5.0):  # back in time, and a gap past max_gap
        f = GroundFilter(PRIOR, GroundFilterConfig(max_gap=1.0))
        _run(f, [_estimate(rng, 5) for _ in range(20)])
        assert abs(f.height - PRIOR.height) > 0.04
        f.predict(1.9 + jump)
        assert f.height == PRIOR.height and f.pitch == 0.0 and f.resets == 1
        assert f.plane_at(0.0).sigma == pytest.approx(PRIOR.sigma)


def test_objects_that_all_disagree_with_the_filter_restart_it():
    """A drifted filter whose prior rejects every object would never hear from them again."""
    rng = np.random.default_rng(6)
    f = GroundFilter(PRIOR)
    _run(f, [_estimate(rng, 5) for _ in range(20)])
    prior = f.predict(2.0)
    lone = estimate_ground(np.array([prior.height + 1.0]), np.array([SIGMA ** 2]), prior.height, prior.sigma,
                           depth=np.array([20.0]))
    f.update(lone)  # one object far off: an outlier, not a verdict on the filter
    assert lone.objects == 0 and lone.candidates == 1 and f.restarts == 0 and f.height != PRIOR.height
    prior = f.predict(2.1)
    z = rng.uniform(8.0, 45.0, 5)
    crowd = estimate_ground(np.full(5, prior.height + 1.0), np.full(5, SIGMA ** 2), prior.height, prior.sigma,
                            depth=z)
    f.update(crowd)
    assert crowd.objects == 0 and crowd.candidates == 5
    assert f.restarts == 1 and f.height == PRIOR.height and f.pitch == 0.0


def _pose(height_up: float = 0.0, forward: float = 0.0, pitch_down: float = 0.0) -> np.ndarray:
    """world_from_camera of a camera raised by ``height_up`` m, moved ``forward`` and pitched down."""
    c, s = math.cos(pitch_down), math.sin(pitch_down)
    T = np.eye(4)
    T[1:3, 1:3] = [[c, s], [-s, c]]  # level_from_camera of rtm3d_core.synth.camera.level_to_camera
    T[:3, 3] = (0.0, -height_up, forward)
    return T


def test_an_ego_pose_moves_the_plane_with_the_camera():
    f = GroundFilter(PRIOR)
    f.predict(0.0, _pose())
    f.predict(0.1, _pose(height_up=0.05, forward=1.0))
    assert f.height == pytest.approx(1.70, abs=1e-6) and f.pitch == pytest.approx(0.0, abs=1e-9)
    f.predict(0.2, _pose(height_up=0.05, forward=2.0, pitch_down=0.01))
    assert f.pitch == pytest.approx(0.01, abs=1e-6) and f.height == pytest.approx(1.70, abs=1e-4)
    # pitched, the camera's forward motion runs towards the road: 1 m at 0.01 rad takes 1 cm off
    f.predict(0.3, _pose(height_up=0.05, forward=2.0, pitch_down=0.01) @ _pose(forward=1.0))
    assert f.height == pytest.approx(1.69, abs=2e-4)


def test_bad_input_is_a_clear_error():
    f = GroundFilter(PRIOR)
    with pytest.raises(ValueError, match="stamp"):
        f.predict(float("nan"))
    with pytest.raises(ValueError, match="4x4"):
        f.predict(0.0, np.eye(3))
    with pytest.raises(ValueError, match="sigma"):
        GroundPrior(1.65, 0.0)
    with pytest.raises(ValueError, match="max_gap"):
        GroundFilterConfig(max_gap=0.0)
    with pytest.raises(TypeError, match="GroundPrior"):
        FrameContext(ground=1.65)
    with pytest.raises(TypeError, match="nothing to filter"):
        GroundFilter(None)


def _calibrated(det: Detector) -> Detector:
    """The tiny checkpoint with the ground spreads a calibrated one has (it is untrained: none)."""
    det.config.solver = replace(det.config.solver, ground_term=True, ground_height=1.65, ground_sigma=0.044,
                                ground_per_image=True, ground_image_sigma=0.04, ground_object_sigma=0.02,
                                ground_free_sigma=(0.045, 0.04, 0.045))
    return det


def test_the_detector_takes_the_frames_ground_prior(tiny_checkpoint, P2):
    det = _calibrated(Detector.from_checkpoint(tiny_checkpoint, precision="fp32"))
    assert det.ground_prior() == GroundPrior(1.65, 0.04)
    img = np.random.default_rng(0).integers(0, 255, (375, 1242, 3), dtype=np.uint8)
    decode = replace(det.config.decode, center_threshold=0.0, vertex_threshold=0.0, max_detections=20)
    heights = {}
    for h in (1.50, 1.90):
        dets, _ = det.detect(img, P2, decode=decode, context=FrameContext(ground=GroundPrior(h, 1e-4)))
        assert det.last_ground is not None and det.last_ground.height == pytest.approx(h, abs=1e-3)
        heights[h] = np.median([d.location[1] for d in dets])
    assert heights[1.90] > heights[1.50] + 0.1  # the boxes stand on the plane they were given
    det.detect(img, P2, decode=decode)  # no context: the configured prior again
    assert abs(det.last_ground.height - 1.50) > 1e-3 and abs(det.last_ground.height - 1.90) > 1e-3
    # the fixed plane takes the prior as the plane itself
    det.config.solver = replace(det.config.solver, ground_per_image=False)
    assert det.solver_for(GroundPrior(1.8, 0.01)).ground_height == 1.8
    assert det.solver_for(None) is det.config.solver
