"""The 3D multi-object tracker (rtm3d_core.tracking) on simulated detections with fixed seeds.

Every detection's noise is drawn from the covariance it carries, so the filter's noise model is the
truth unless a test says otherwise. 10 Hz unless a test says otherwise.
"""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from rtm3d_core.core.detection import Detection
from rtm3d_core.core.geometry import rotation_y_matrix, wrap_angle
from rtm3d_core.tracking import Track, Tracker, TrackerConfig, kalman
from rtm3d_core.tracking.measurement import detection_covariances

DT = 0.1
HEIGHT = 1.6  # bottom-face y of every simulated object (camera 1.6 m above a flat road)
DIMS = {"Car": (1.5, 1.6, 3.9), "Pedestrian": (1.75, 0.6, 0.8), "Cyclist": (1.7, 0.6, 1.8)}


def detection(x, z, yaw=0.3, sigma=(0.1, 0.05, 0.3, 0.05), cls="Car", score=0.9, covariance="diag"):
    """A box at (x, HEIGHT, z); ``covariance`` "diag" (from ``sigma``: x, y, z, yaw), None or an array."""
    cov = np.diag(np.square(sigma)) if isinstance(covariance, str) else covariance
    return Detection(class_name=cls, score=score, box2d=np.array([10.0, 20.0, 30.0, 40.0]),
                     location=np.array([x, HEIGHT, z]), dimensions=np.array(DIMS[cls]), rotation_y=float(yaw),
                     alpha=0.0, covariance=cov)


def noisy(rng, x, z, yaw=0.3, sigma=(0.1, 0.05, 0.3, 0.05), cls="Car", y=HEIGHT):
    """A detection of the box at (x, y, z, yaw) with noise drawn from its own (diagonal) covariance."""
    e = rng.normal(0.0, 1.0, 4) * np.asarray(sigma)
    d = detection(x + e[0], z + e[2], wrap_angle(yaw + e[3]), sigma, cls)
    d.location[1] = y + e[1]
    return d


def by_id(tracks):
    return {t.id: t for t in tracks}


def test_constant_velocity_object_is_recovered():
    """Velocity within 0.3 m/s after 20 frames, and the filtered position closer to the truth than
    the detections (over frames 5-19), for every one of 8 seeds."""
    velocity = np.array([3.0, 1.0])  # (vx, vz) m/s
    sigma = (0.1, 0.05, 0.3, 0.05)
    costs = []
    for seed in range(8):
        rng, tracker = np.random.default_rng(seed), Tracker()
        raw, filtered = [], []
        for k in range(20):
            truth = np.array([-5.0, 20.0]) + velocity * DT * k
            det = noisy(rng, *truth, sigma=sigma)
            tracks = tracker.update([det], k * DT)
            if k >= 5:
                costs.append(tracker.stats.mean_association_cost)
                (track,) = tracks
                raw.append(det.location[[0, 2]] - truth)
                filtered.append(track.box.location[[0, 2]] - truth)
        assert track.id == 0 and track.hits == 20 and not track.coasting
        error = np.hypot(*(track.velocity[[0, 2]] - velocity))
        assert error < 0.3, (seed, track.velocity)
        assert track.velocity[1] == 0.0
        assert np.sqrt(np.mean(np.square(filtered))) < np.sqrt(np.mean(np.square(raw))), seed
        # The filter knows how sure it is: the velocity covariance is small and positive definite.
        assert np.all(np.linalg.eigvalsh(track.velocity_covariance) > 0.0)
        assert np.sqrt(np.trace(track.velocity_covariance)) < 0.6
        assert abs(track.box.rotation_y - 0.3) < 0.05 and track.box.covariance.shape == (4, 4)
        np.testing.assert_allclose(track.box.dimensions, DIMS["Car"])
    # The squared Mahalanobis distances average about 2 (their degrees of freedom): the noise models fit.
    assert 1.4 < np.mean(costs) < 2.6, np.mean(costs)


def test_an_occlusion_of_three_frames_is_bridged_with_the_same_id():
    for output_coasting in (False, True):
        rng = np.random.default_rng(1)
        tracker = Tracker(TrackerConfig(output_coasting=output_coasting))
        seen = []
        for k in range(25):
            truth = (-4.0 + 2.0 * DT * k, 15.0 + 0.5 * DT * k)
            occluded = 10 <= k < 13
            tracks = tracker.update([] if occluded else [noisy(rng, *truth)], k * DT)
            if occluded:
                if output_coasting:
                    (track,) = tracks
                    assert track.coasting and track.misses == k - 9
                    assert np.isnan(track.box.box2d).all()  # no detection this frame
                    # The prediction keeps moving with the track's velocity.
                    assert abs(track.box.location[0] - truth[0]) < 0.5
                else:
                    assert tracks == []
            elif k >= 2:
                (track,) = tracks
                assert not track.coasting and track.misses == 0
                seen.append(track.id)
        assert set(seen) == {0}
        assert track.hits == 22 and track.age == 24


@pytest.mark.parametrize("seed", range(4))
def test_two_pedestrians_crossing_paths_keep_their_ids(seed):
    """Opposite walks 0.5 m apart in depth, at the same x at the same moment (t = 1.5 s), with 0.3 m
    depth noise: only the motion model can tell them apart. Which track is which is read while they
    are more than 1.5 m apart, before and after the crossing."""
    rng, tracker = np.random.default_rng(seed), Tracker()
    sigma = (0.1, 0.05, 0.3, 0.1)
    history = {0: [], 1: []}
    for k in range(40):
        t = k * DT
        truths = [(-3.0 + 2.0 * t, 12.0), (3.0 - 2.0 * t, 12.5)]
        dets = [noisy(rng, x, z, yaw=0.0, sigma=sigma, cls="Pedestrian") for x, z in truths]
        order = rng.permutation(2)  # the detector's order says nothing
        tracks = tracker.update([dets[i] for i in order], t)
        assert len(tracks) == (0 if k < 2 else 2), k
        if k < 2 or abs(truths[0][0] - truths[1][0]) < 1.5:
            continue
        for i, (x, z) in enumerate(truths):
            nearest = min(tracks, key=lambda tr: np.hypot(tr.box.location[0] - x, tr.box.location[2] - z))
            history[i].append(nearest.id)
    assert set(history[0]) == {0} or set(history[0]) == {1}, history
    assert set(history[1]) == {1 - history[0][0]}, history
    assert len(history[0]) > 20
    assert tracker.stats.mean_association_cost < 9.21


def test_births_after_min_hits_and_deaths_after_max_misses():
    config = TrackerConfig(output_coasting=True)
    assert config.min_hits == 3 and config.misses_allowed() == 5  # 0.5 s at 10 Hz
    assert TrackerConfig(frame_rate_hz=30.0).misses_allowed() == 15
    assert TrackerConfig(max_misses=2).misses_allowed() == 2
    with pytest.raises(ValueError, match="min_hits"):
        TrackerConfig(min_hits=0)
    tracker = Tracker(config)
    # Tentative: two hits, a miss (dies unseen), then three hits: a new track, shown at its third hit.
    for k, (detected, shown) in enumerate([(1, 0), (1, 0), (0, 0), (1, 0), (1, 0), (1, 1)]):
        tracks = tracker.update([detection(1.0, 10.0)] if detected else [], k * DT)
        assert len(tracks) == shown, k
    assert tracks[0].id == 1 and tracks[0].hits == 3  # id 0 died tentative; ids are not reused
    # Confirmed: coasts (shown, flagged) for 5 missed frames, deleted at the 6th.
    for miss in range(1, 7):
        tracks = tracker.update([], (5 + miss) * DT)
        if miss <= 5:
            (track,) = tracks
            assert track.coasting and track.misses == miss and track.id == 1
        else:
            assert tracks == [] and tracker.stats.deleted == 1
    # The object comes back: a new id, after min_hits again.
    for k in range(12, 15):
        tracks = tracker.update([detection(1.0, 10.0)], k * DT)
    assert [t.id for t in tracks] == [2]


def test_time_running_backwards_resets_every_track():
    tracker = Tracker()
    for k in range(5):
        (old,) = tracker.update([detection(2.0, 12.0)], 100.0 + k * DT) or [None]
    assert old is not None and old.id == 0
    assert tracker.update([detection(2.0, 12.0)], 99.0) == [] and tracker.stats.reset
    tracker.update([detection(2.0, 12.0)], 99.1)
    assert not tracker.stats.reset
    (new,) = tracker.update([detection(2.0, 12.0)], 99.2)
    assert new.id == 1 and new.hits == 3
    # A gap longer than time_jump_reset_s resets too; one within it does not.
    tracker.update([detection(2.0, 12.0)], 99.2 + 0.9)
    assert not tracker.stats.reset
    assert tracker.update([detection(2.0, 12.0)], 99.2 + 0.9 + 1.5) == [] and tracker.stats.reset
    tracker.reset()
    assert tracker.update([detection(2.0, 12.0)], 0.0) == []


def _turning_drive(frames, speed=8.0, yaw_rate=0.2):
    """Per frame: (world-from-camera pose in a z-up map frame, start-camera-from-camera transform, ego
    yaw) of an ego driving a right-hand curve at ``speed`` (its yaw, like rotation_y, grows by
    ``yaw_rate`` rad/s about the camera's y axis)."""
    # The map frame is x forward, y left, z up at the start; the camera is x right, y down, z forward.
    map_from_start = np.eye(4)
    map_from_start[:3, :3] = [[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]]
    map_from_start[:3, 3] = (100.0, 50.0, 1.6)
    poses = []
    for k in range(frames):
        t = k * DT
        theta = yaw_rate * t
        start_from_cam = np.eye(4)
        start_from_cam[:3, :3] = rotation_y_matrix(theta)
        r = speed / yaw_rate
        start_from_cam[:3, 3] = (r * (1.0 - np.cos(theta)), 0.0, r * np.sin(theta))
        poses.append((map_from_start @ start_from_cam, start_from_cam, theta))
    return poses


def test_ego_motion_compensation_on_a_turning_drive():
    """A parked car seen from an ego turning at 8 m/s: with the ego poses its world velocity is ~0 and
    its box is right in every camera frame; without them its velocity relative to the ego is not."""
    parked, parked_yaw = np.array([12.0, HEIGHT, 45.0]), 0.4  # in the start camera frame
    sigma = (0.1, 0.05, 0.3, 0.05)
    for seed, with_pose in ((3, True), (4, True), (3, False)):
        rng, tracker = np.random.default_rng(seed), Tracker()
        for k, (world_from_cam, start_from_cam, theta) in enumerate(_turning_drive(40)):
            R, t = start_from_cam[:3, :3], start_from_cam[:3, 3]
            here = R.T @ (parked - t)  # the parked car in this camera frame
            yaw_here = wrap_angle(parked_yaw - theta)
            det = noisy(rng, here[0], here[2], yaw=yaw_here, sigma=sigma)
            tracks = tracker.update([det], k * DT, ego_pose=world_from_cam if with_pose else None)
        (track,) = tracks
        assert track.id == 0
        if with_pose:
            assert track.velocity_world is not None and np.linalg.norm(track.velocity_world) < 0.3
            assert np.linalg.norm(track.velocity) < 0.3  # the same absolute velocity, camera axes
            assert np.linalg.norm(track.box.location - here) < 0.5
            assert abs(wrap_angle(track.box.rotation_y - yaw_here)) < 0.1
        else:
            assert track.velocity_world is None
            assert np.linalg.norm(track.velocity) > 3.0


def test_world_velocity_of_a_moving_car_is_its_own_not_the_egos():
    """The same drive with a car crossing at 5 m/s along the start camera's x: its world velocity (in
    the map frame: x forward, y left) and camera-axes velocity both say so."""
    rng, tracker = np.random.default_rng(4), Tracker()
    for k, (world_from_cam, start_from_cam, theta) in enumerate(_turning_drive(40)):
        R, t = start_from_cam[:3, :3], start_from_cam[:3, 3]
        car = np.array([-5.0 + 5.0 * k * DT, HEIGHT, 40.0])
        here = R.T @ (car - t)
        det = noisy(rng, here[0], here[2], yaw=wrap_angle(0.0 - theta), sigma=(0.15, 0.05, 0.4, 0.05))
        tracks = tracker.update([det], k * DT, ego_pose=world_from_cam)
    (track,) = tracks
    np.testing.assert_allclose(track.velocity_world, [0.0, -5.0, 0.0], atol=0.5)  # start-camera +x = map -y
    np.testing.assert_allclose(track.velocity, R.T @ [5.0, 0.0, 0.0], atol=0.5)


def test_a_heading_flipped_by_pi_does_not_flip_the_track():
    for yaw in (0.3, 3.1):  # 3.1: the flipped measurement lands across the wrap at -pi
        tracker = Tracker()
        for k in range(10):
            tracker.update([detection(3.0, 15.0, yaw=yaw)], k * DT)
        for k in range(10, 14):  # the detector turns the box around for a few frames
            (track,) = tracker.update([detection(3.0, 15.0, yaw=wrap_angle(yaw + np.pi))], k * DT)
            assert abs(wrap_angle(track.box.rotation_y - yaw)) < 0.05, (yaw, track.box.rotation_y)
        # Across the wrap: 3.1 and -3.1 are 0.08 apart, not 6.2; the track stays near +-pi.
        (track,) = tracker.update([detection(3.0, 15.0, yaw=wrap_angle(yaw + 0.08))], 1.4)
        assert abs(wrap_angle(track.box.rotation_y - yaw)) < 0.1


def test_a_car_born_facing_backwards_is_turned_by_its_motion_with_ego_poses():
    rng, tracker = np.random.default_rng(5), Tracker()
    for k in range(30):  # drives along +x (rotation_y 0) but every detection says pi
        det = noisy(rng, -5.0 + 6.0 * k * DT, 20.0, yaw=np.pi, sigma=(0.1, 0.05, 0.3, 0.05))
        tracks = tracker.update([det], k * DT, ego_pose=np.eye(4))
    assert abs(wrap_angle(tracks[0].box.rotation_y)) < 0.2


def test_a_far_uncertain_detection_moves_the_track_less_than_a_near_sure_one():
    moved = {}
    for name, sigma in (("near", (0.1, 0.05, 0.1, 0.05)), ("far", (1.0, 0.2, 3.0, 0.2))):
        tracker = Tracker()
        for k in range(10):
            (before,) = tracker.update([detection(2.0, 20.0)], k * DT) or [None]
        (after,) = tracker.update([detection(2.3, 20.0, sigma=sigma)], 1.0)
        moved[name] = abs(after.box.location[0] - before.box.location[0])
    assert moved["near"] > 0.05 and moved["far"] < 0.2 * moved["near"], moved


def test_measurement_noise_from_the_covariance_with_a_floor_and_a_depth_scaled_default():
    config = TrackerConfig()
    cov = np.array([[0.01, 0.0, 0.002, 0.001], [0.0, 0.01, 0.0, 0.0], [0.002, 0.0, 0.04, 0.0],
                    [0.001, 0.0, 0.0, 0.01]])
    dets = [detection(1.0, 10.0, covariance=cov), detection(1.0, 10.0, sigma=(0.01, 0.01, 0.01, 0.001)),
            detection(1.0, 10.0, covariance=None), detection(4.0, 40.0, covariance=None),
            detection(1.0, 10.0, covariance=np.full((4, 4), np.nan))]
    position = np.stack([d.location for d in dets])
    out = detection_covariances(dets, position, config)
    np.testing.assert_allclose(out[0], cov)  # above every floor: as given
    np.testing.assert_allclose(np.sqrt(np.diag(out[1])), [0.1, 0.1, 0.1, 0.05])  # raised to the floors
    assert out[3][2, 2] > 10.0 * out[2][2, 2]  # no covariance: depth error grows with range
    assert out[2][2, 2] > 4.0 * out[2][0, 0]  # ... and dominates the lateral error
    np.testing.assert_allclose(out[4], out[2])  # unusable covariance: the default
    assert np.all(np.linalg.eigvalsh(out) > 0.0)


def test_classes_gate_and_outputs_are_the_tracks_own():
    tracker = Tracker()
    for k in range(3):
        tracks = tracker.update([detection(2.0, 12.0, cls="Car"), detection(2.1, 12.0, cls="Pedestrian")], k * DT)
    assert sorted((t.class_name, t.id) for t in tracks) == [("Car", 0), ("Pedestrian", 1)]
    assert all(isinstance(t, Track) and t.box.class_name == t.class_name for t in tracks)
    # A caller editing an output does not edit the tracker.
    tracks[0].box.location[:] = 99.0
    tracks[0].box.dimensions[:] = 99.0
    again = by_id(tracker.update([detection(2.0, 12.0, cls="Car"), detection(2.1, 12.0, cls="Pedestrian")], 0.3))
    assert abs(again[0].box.location[0] - 2.0) < 0.1 and again[0].box.dimensions[0] < 2.0
    # Detections with a NaN box are ignored, and an empty frame is fine.
    bad = dataclasses.replace(detection(2.0, 12.0), location=np.array([np.nan, 1.6, 12.0]))
    assert len(tracker.update([bad], 0.4)) == 0 and tracker.stats.matched == 0
    assert tracker.update([], 0.5) == []
    with pytest.raises(ValueError):
        tracker.update([], float("nan"))
    with pytest.raises(ValueError):
        tracker.update([], 0.6, ego_pose=np.eye(3))


def test_trails_hold_the_last_filtered_centres_in_the_current_camera_frame():
    """trail_length 5: each track's trail is its last <= 5 filtered bottom-face centres, oldest first and
    ending with the current box; with ego poses on the turning drive the parked car's trail stays on the
    car in the current camera frame (a path over ground), and editing a trail does not edit the tracker."""
    assert Tracker().update([detection(1.0, 10.0)], 0.0) == [] and TrackerConfig().trail_length == 0
    rng, tracker = np.random.default_rng(6), Tracker(TrackerConfig(trail_length=5))
    parked = np.array([12.0, HEIGHT, 45.0])
    lengths, mover = [], None
    for k, (world_from_cam, start_from_cam, theta) in enumerate(_turning_drive(12)):
        R, t = start_from_cam[:3, :3], start_from_cam[:3, 3]
        here = R.T @ (parked - t)
        moving = R.T @ (np.array([-5.0 + 5.0 * k * DT, HEIGHT, 30.0]) - t)
        dets = [noisy(rng, here[0], here[2], yaw=wrap_angle(0.4 - theta)),
                noisy(rng, moving[0], moving[2], yaw=wrap_angle(-theta))]
        tracks = by_id(tracker.update(dets, k * DT, ego_pose=world_from_cam))
        if tracks:
            lengths.append(len(tracks[0].trail))
            mover = tracks[1]
    assert lengths == [3, 4, 5, 5, 5, 5, 5, 5, 5, 5]  # confirmed at the third hit, with its three centres
    parked_track = tracks[0]
    np.testing.assert_allclose(parked_track.trail[-1], parked_track.box.location)
    assert np.linalg.norm(parked_track.trail - here, axis=1).max() < 0.6  # over ground: it did not move
    # The crossing car's trail runs along its path: 5 m/s over the 4 steps between its oldest and newest.
    assert 1.2 < np.linalg.norm(mover.trail[-1] - mover.trail[0]) < 2.8
    parked_track.trail[:] = 99.0
    again = by_id(tracker.update(dets, 1.2, ego_pose=world_from_cam))
    assert np.abs(again[0].trail).max() < 60.0
    assert np.isfinite(again[0].yaw_rate_variance) and again[0].yaw_rate_variance > 0.0
    with pytest.raises(ValueError, match="trail_length"):
        TrackerConfig(trail_length=-1)


def test_reported_covariances_are_the_filters_times_the_configured_factors():
    """TrackerConfig.reported_*_variance_scale widen what the tracks report (box x and z, velocity), not
    the filter: the same detections give the same boxes and velocities with the factors at 1, and with
    white detection noise (the model of the filter without its depth bias state) the factor-1 covariances
    are the consistent ones."""
    # Without the heading constraint: its pseudo-measurement is information beyond the white-noise model.
    plain = TrackerConfig(reported_position_variance_scale=1.0, reported_velocity_variance_scale=1.0,
                          depth_bias_share=0.0, heading_velocity_classes=())
    default = TrackerConfig(depth_bias_share=0.0, heading_velocity_classes=())
    assert default.reported_position_variance_scale > 1.0 and default.reported_velocity_variance_scale > 1.0
    ellipse_86 = -2.0 * np.log(1.0 - 0.8647)  # chi-square 2 dof
    inside = {"own": [], "scaled": []}
    for seed in range(6):
        rng = np.random.default_rng(seed)
        trackers = {"own": Tracker(plain), "scaled": Tracker(default)}
        for k in range(30):
            truth = np.array([-4.0, 25.0]) + np.array([2.0, -3.0]) * DT * k
            det = noisy(rng, *truth, sigma=(0.15, 0.05, 0.6, 0.05))
            pose = np.eye(4)
            pose[0, 3] = 0.3 * k  # the ego drifting sideways: the posed path rotates nothing but moves
            out = {name: t.update([det], k * DT, ego_pose=pose) for name, t in trackers.items()}
            if k < 10:
                continue
            (own,), (scaled,) = out["own"], out["scaled"]
            np.testing.assert_allclose(scaled.box.location, own.box.location)
            np.testing.assert_allclose(scaled.velocity, own.velocity)
            s_p, s_v = default.reported_position_variance_scale, default.reported_velocity_variance_scale
            d = np.sqrt([s_p, 1.0, s_p, 1.0])
            np.testing.assert_allclose(scaled.box.covariance, own.box.covariance * np.outer(d, d), rtol=1e-12)
            np.testing.assert_allclose(scaled.velocity_covariance, own.velocity_covariance * s_v, rtol=1e-12)
            assert np.all(np.linalg.eigvalsh(scaled.box.covariance) > 0.0)
            for name, track in (("own", own), ("scaled", scaled)):
                e = track.box.location[[0, 2]] - truth
                cov = track.box.covariance[np.ix_([0, 2], [0, 2])]
                inside[name].append(float(e @ np.linalg.solve(cov, e)) <= ellipse_86)
    # White noise: the filter's own ellipse holds about 86 % of the errors; the widened one far more.
    assert 0.75 < np.mean(inside["own"]) < 0.95
    assert np.mean(inside["scaled"]) > np.mean(inside["own"]) + 0.05
    with pytest.raises(ValueError, match="variance scales"):
        TrackerConfig(reported_velocity_variance_scale=0.0)



def _persistent_depth_error_run(config: TrackerConfig, seed: int, frames: int = 60, share: float = 0.7,
                                time_s: float = 0.2, sigma: float = 1.5):
    """A car closing at 5 m/s from 40 m whose detections' depth error is what the bias state models: a share of
    its variance an AR(1) process of time constant ``time_s``, the rest white. (velocity error, its NEES
    under the filter's own velocity covariance) at the end; NaN when the track did not last."""
    rng, tracker = np.random.default_rng(seed), Tracker(config)
    velocity, decay = np.array([0.0, -5.0]), np.exp(-DT / time_s)
    bias = rng.normal(0.0, np.sqrt(share) * sigma)
    covariance = np.diag(np.square([0.1, 0.05, sigma, 0.05]))
    for k in range(frames):
        truth = np.array([3.0, 40.0]) + velocity * DT * k
        ray = truth / np.linalg.norm(truth)
        bias = decay * bias + np.sqrt(1.0 - decay ** 2) * np.sqrt(share) * sigma * rng.normal()
        xz = truth + (bias + np.sqrt(1.0 - share) * sigma * rng.normal()) * ray
        tracks = tracker.update([detection(*xz, 0.0, covariance=covariance)], k * DT)
    if len(tracks) != 1 or tracks[0].id != 0:
        return np.nan, np.nan
    error = tracks[0].velocity[[0, 2]] - velocity
    return float(np.hypot(*error)), float(error @ np.linalg.solve(tracks[0].velocity_covariance, error))


def test_a_persistent_depth_error_is_told_from_motion_by_the_depth_bias_state():
    """Detections whose depth error persists over frames as the bias model says (share 0.7, 0.2 s): the
    white-noise filter (depth_bias_share 0) reads part of it as motion and is surer of its velocity than it
    should be; with the bias in the state the velocity error over 60 drives is no larger and its covariance
    fits it better (median NEES of 2 dof nearer 1.39). Manoeuvre adaptation off, to see the filter alone."""
    white = dataclasses.replace(TrackerConfig(), depth_bias_share=0.0, reported_velocity_variance_scale=1.0,
                                max_noise_scale=1.0)
    biased = dataclasses.replace(white, depth_bias_share=0.7, depth_bias_time_s=0.2)
    runs = {name: np.array([_persistent_depth_error_run(cfg, seed) for seed in range(60)])
            for name, cfg in (("white", white), ("biased", biased))}
    for r in runs.values():
        assert np.isfinite(r[:, 0]).sum() >= 45  # a lone car at 40-10 m keeps its track
    rmse = {name: np.sqrt(np.nanmean(r[:, 0] ** 2)) for name, r in runs.items()}
    nees = {name: np.nanmedian(r[:, 1]) for name, r in runs.items()}
    assert rmse["biased"] <= rmse["white"], rmse
    assert nees["white"] > 2.2 and abs(np.log(nees["biased"] / 1.39)) < abs(np.log(nees["white"] / 1.39)), nees

def test_without_a_depth_bias_share_the_filter_has_six_states_and_tracks_as_seven_with_a_zero_bias():
    """depth_bias_share 0 is the white-noise filter, run without the bias column (kalman.GROUND_SIZE): its
    tracks are those of the seven-state filter whose bias has variance 0 (a share, but no class given it)."""
    six, seven = Tracker(TrackerConfig(depth_bias_share=0.0)), Tracker(
        TrackerConfig(depth_bias_share=0.7, depth_bias_classes=()))
    rng = np.random.default_rng(3)
    for k in range(15):
        dets = [noisy(rng, 1.0, 20.0 + 0.5 * k), noisy(rng, -4.0, 35.0 - 0.8 * k)]
        out6, out7 = six.update(dets, k * DT), seven.update(dets, k * DT)
        assert [t.id for t in out6] == [t.id for t in out7]
        for t6, t7 in zip(out6, out7):
            np.testing.assert_allclose(t6.box.location, t7.box.location, atol=1e-9)
            np.testing.assert_allclose(t6.velocity, t7.velocity, atol=1e-9)
            np.testing.assert_allclose(t6.velocity_covariance, t7.velocity_covariance, atol=1e-9)
    assert six._bank.state.shape[1] == kalman.GROUND_SIZE and seven._bank.state.shape[1] == kalman.STATE_SIZE
    assert len(out6) == 2 and np.all(seven._bank.cov[:, kalman.BIAS] == 0.0)


def test_low_scoring_detections_update_tracks_but_start_none():
    """birth_min_score: a Car below it never starts a track, yet keeps an existing one alive and moving;
    classes not listed start from any score."""
    tracker = Tracker(TrackerConfig(birth_min_score={"Car": 0.15}))
    for k in range(5):
        tracks = tracker.update([detection(-3.0, 20.0, score=0.05), detection(3.0, 20.0, cls="Cyclist", score=0.05)],
                                k * DT)
    assert [t.class_name for t in tracks] == ["Cyclist"] and len(tracker._bank) == 1
    tracker.reset()
    for k in range(5):
        tracks = tracker.update([detection(0.0, 20.0 + 0.5 * k, score=0.9 if k == 0 else 0.05)], k * DT)
    (track,) = tracks
    assert track.hits == 5 and track.velocity[2] > 2.0


def test_the_depth_bias_state_is_only_for_its_classes():
    """depth_bias_classes (Car): a Pedestrian's track keeps no bias, a Car's carries its share of the depth variance."""
    rng = np.random.default_rng(4)
    tracker = Tracker(TrackerConfig(depth_bias_share=0.7, depth_bias_classes=("Car",)))
    for k in range(5):
        tracker.update([noisy(rng, -3.0, 20.0), noisy(rng, 3.0, 15.0, cls="Pedestrian")], k * DT)
    names = [tracker._classes.names[c] for c in tracker._bank.class_index]
    bias_var = dict(zip(names, tracker._bank.bias_var))
    assert bias_var["Pedestrian"] == 0.0 and 0.5 * 0.3 ** 2 < bias_var["Car"] < 0.3 ** 2


def _crossing_car_velocity_errors(config: TrackerConfig, seed: int, posed: bool = True) -> np.ndarray:
    """Velocity errors [frames, 2] of a car crossing the view at 8 m/s along x at 30 m, its heading along
    its motion (rotation_y 0), with a monocular box's depth noise (sigma 1.5 m, x 0.2 m): the depth noise is
    sideways to the car's heading. After 15 frames to settle."""
    rng, tracker, errors = np.random.default_rng(seed), Tracker(config), []
    for k in range(40):
        det = noisy(rng, -16.0 + 8.0 * k * DT, 30.0, yaw=0.0, sigma=(0.2, 0.05, 1.5, 0.05))
        tracks = tracker.update([det], k * DT, ego_pose=np.eye(4) if posed else None)
        if k >= 15 and tracks:
            errors.append(tracks[0].velocity[[0, 2]] - [8.0, 0.0])
    return np.array(errors)


def test_a_car_is_held_to_its_heading_which_takes_out_the_sideways_depth_noise():
    """With ego poses the car's velocity along its normal is held near 0 (heading_velocity_classes): its
    velocity error, mostly the depth noise read as motion along z, shrinks to well under half."""
    free = dataclasses.replace(TrackerConfig(), heading_velocity_classes=())
    held = TrackerConfig()
    assert "Car" in held.heading_velocity_classes
    err = {name: np.concatenate([_crossing_car_velocity_errors(cfg, seed) for seed in range(8)])
           for name, cfg in (("free", free), ("held", held))}
    rmse = {name: float(np.sqrt(np.mean(np.sum(e ** 2, axis=1)))) for name, e in err.items()}
    sideways = {name: float(np.sqrt(np.mean(e[:, 1] ** 2))) for name, e in err.items()}
    assert sideways["held"] < 0.4 * sideways["free"], sideways
    assert rmse["held"] < 0.6 * rmse["free"], rmse
    assert np.sqrt(np.mean(err["held"][:, 0] ** 2)) < 1.0  # the speed along the heading is kept


def test_without_ego_poses_the_heading_does_not_hold_the_velocity():
    """An ego-relative velocity does not follow the object's heading: without poses the constraint is off,
    the tracks are those of a tracker without it."""
    free = dataclasses.replace(TrackerConfig(), heading_velocity_classes=())
    a = _crossing_car_velocity_errors(TrackerConfig(), 2, posed=False)
    b = _crossing_car_velocity_errors(free, 2, posed=False)
    np.testing.assert_array_equal(a, b)


def test_a_wrong_yaw_does_not_turn_a_well_measured_motion():
    """The gate: a car driving along x whose every box says it points along z (a 90 degree yaw error, sure
    of itself) keeps the velocity its positions show, not one forced onto the wrong heading."""
    rng, tracker = np.random.default_rng(6), Tracker()
    for k in range(40):
        det = noisy(rng, -16.0 + 8.0 * k * DT, 20.0, yaw=np.pi / 2, sigma=(0.1, 0.05, 0.3, 0.05))
        tracks = tracker.update([det], k * DT, ego_pose=np.eye(4))
    (track,) = tracks
    assert track.id == 0
    np.testing.assert_allclose(track.velocity[[0, 2]], [8.0, 0.0], atol=1.0)


def _parked_car_leaving_the_view(config: TrackerConfig, image_size) -> np.ndarray:
    """Velocity [2] of a parked car at x = -12 m passed by the ego at 10 m/s (ego poses): 20 frames fully in
    view, then 8 frames cut by the image's left edge whose boxes drift away (+0.6 m a frame of depth, as the
    shipped model's do)."""
    rng, tracker = np.random.default_rng(8), Tracker(config)
    for k in range(28):
        pose = np.eye(4)
        pose[2, 3] = 1.0 * k  # the ego drives along z at 10 m/s
        det = noisy(rng, -12.0, 40.0 - 1.0 * k + 0.6 * max(0, k - 19), yaw=-np.pi / 2, sigma=(0.1, 0.05, 0.4, 0.05))
        if k >= 20:
            det.box2d = np.array([0.0, 150.0, 90.0, 260.0])  # cut by the left edge
        tracks = tracker.update([det], k * DT, ego_pose=pose, image_size=image_size)
    (track,) = tracks
    return track.velocity_world[[0, 2]]


def test_boxes_cut_by_the_image_edge_leave_a_confirmed_tracks_velocity_alone():
    """edge_holds_velocity: the drifting boxes of a parked car leaving the view move its track, not its
    velocity; without the image's size (or with the option off) they make it drive off."""
    held = _parked_car_leaving_the_view(TrackerConfig(), (1242, 375))
    assert np.linalg.norm(held) < 0.5, held
    for config, size in ((TrackerConfig(), None), (TrackerConfig(edge_holds_velocity=False), (1242, 375))):
        assert np.linalg.norm(_parked_car_leaving_the_view(config, size)) > 1.5
