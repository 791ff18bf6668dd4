"""The flow of a track's 3D box between frames (rtm3d_core.tracking.box_flow) and the tracker's use of it
as a range-rate measurement, on rendered images whose true motion is known."""
from __future__ import annotations

import dataclasses

import cv2
import numpy as np
import pytest

from rtm3d_core.core.detection import Detection
from rtm3d_core.tracking import Tracker, TrackerConfig
from rtm3d_core.tracking.box_flow import measure_box_flow, ray_box_depths, to_gray

from rendered_car import AWAY, CAR, CX, CY, F, FLAT, H, P, W, box, render

def test_a_known_motion_is_measured_to_a_few_centimetres():
    """Cars at 25 m moving up to 2 m in depth between two noisy frames (20 draws): the depth motion
    unbiased to 3 cm, its median error under 8 cm (0.35 % of the range), and the sigma (times the
    tracker's default factor) covering 90 % of the errors at 3 sigma; from the right 2D box and from none."""
    scale = TrackerConfig().flow_sigma_scale
    for start_from_box in (True, False):
        errors, z_scores = [], []
        for seed in range(20):
            rng = np.random.default_rng(seed)
            x, dz = rng.uniform(-3.0, 3.0), rng.uniform(-2.0, 2.0)
            before, box0 = render(x, 25.0, rng)
            after, box1 = render(x + 0.1, 25.0 + dz, rng)
            m = measure_box_flow(before, after, P, box0, box1 if start_from_box else None, *box(x, 25.0),
                                 config=FLAT)
            assert m is not None and m.points >= 6
            errors.append(m.translation[2] - dz)
            z_scores.append((m.translation[2] - dz) / (scale * np.sqrt(m.covariance[2, 2])))
            assert abs(m.translation[0] - 0.1) < 0.05
        assert abs(np.mean(errors)) < 0.03, np.mean(errors)
        assert np.median(np.abs(errors)) < 0.08, errors
        assert np.mean(np.abs(z_scores) < 3.0) >= 0.9, z_scores


def test_a_near_car_moving_tens_of_pixels_is_followed_from_its_new_box():
    """A car 8 m away moving 0.8 m sideways and closing by 0.6 m: 50 px of motion and 10 % growth."""
    before, box0 = render(-1.0, 8.0)
    after, box1 = render(-0.2, 7.4)
    m = measure_box_flow(before, after, P, box0, box1, *box(-1.0, 8.0), config=FLAT)
    assert m is not None
    np.testing.assert_allclose(m.translation[[0, 2]], [0.8, -0.6], atol=0.05)


def test_an_occluder_is_left_out_when_its_box_is_known():
    """A 1 m face passing 10 m in front of half the car, moving 0.5 m towards the camera while the car
    keeps still: given the occluder's box its corners are dropped and the car's motion is right; without
    it the fit takes the occluder's motion or gives up."""
    rng = np.random.default_rng(5)
    before, box0 = render(0.0, 30.0, rng, occluder=(0.5, 20.0))
    after, box1 = render(0.0, 30.0, rng, occluder=(0.5, 19.5))
    occluder = np.array([[0.5, 1.2, 20.5, 1.0, 1.0, 1.0, AWAY]])
    m = measure_box_flow(before, after, P, box0, box1, *box(0.0, 30.0), occluders=occluder, config=FLAT)
    assert m is not None and abs(m.translation[2]) < 0.1, m
    blind = measure_box_flow(before, after, P, box0, box1, *box(0.0, 30.0), config=FLAT)
    assert blind is None or abs(blind.translation[2]) > 2 * abs(m.translation[2]) + 0.05, blind


def test_rays_enter_the_box_on_its_near_face_and_miss_beside_it():
    location, dims, ry = box(1.0, 20.0)
    centre_pixel = np.array([[CX + F * 1.0 / (20.0 - 1.95), CY + F * 0.85 / (20.0 - 1.95)]])
    beside = np.array([[CX + F * 3.0 / 18.0, CY]])
    points = ray_box_depths(P, np.vstack([centre_pixel, beside]), location, dims, ry)
    np.testing.assert_allclose(points[0], [1.0, 0.85, 20.0 - 1.95], atol=1e-9)
    assert np.isnan(points[1]).all()
    behind = ray_box_depths(P, centre_pixel, location, dims, ry, behind_face=0.5)
    assert behind[0, 2] > points[0, 2] + 0.49


def test_no_measurement_without_texture_small_boxes_or_unusable_input():
    flat = np.full((H, W), 100, np.uint8)
    box2d = np.array([300.0, 100.0, 360.0, 150.0])
    assert measure_box_flow(flat, flat, P, box2d, None, *box(0.0, 10.0)) is None  # no corners
    before, _ = render(0.0, 30.0)
    assert measure_box_flow(before, before, P, np.array([300.0, 100.0, 306.0, 105.0]), None, *box(0.0, 30.0)) is None
    assert measure_box_flow(before, before, P, np.array([np.nan, 1.0, 50.0, 60.0]), None, *box(0.0, 30.0)) is None
    assert to_gray(np.dstack([before] * 3)).shape == before.shape
    with pytest.raises(ValueError, match="image must be"):
        to_gray(np.zeros((4, 4, 2), np.uint8))


def detection(x: float, z: float, box2d: np.ndarray) -> Detection:
    """A car box at (x, z) whose depth error is along z, with a covariance that says so."""
    return Detection(class_name="Car", score=0.9, box2d=box2d, location=np.array([x, 1.6, z]),
                     dimensions=np.array(CAR), rotation_y=AWAY, alpha=0.0,
                     covariance=np.diag(np.square([0.1, 0.05, 0.04 * z, 0.05])))


def closing_car_velocity_errors(config: TrackerConfig, with_images: bool, seed: int) -> np.ndarray:
    """|vz error| over frames 10-29 of an oncoming car (world at rest, camera frame tracking) whose
    detected depth carries a slowly drifting bias of 4 % of the range, like a monocular network's."""
    rng = np.random.default_rng(seed)
    tracker, errors, bias = Tracker(config), [], 0.0
    vz = -15.0
    for k in range(30):
        z = 45.0 + vz * 0.1 * k
        image, box2d = render(1.5, z, rng)
        bias = 0.8 * bias + 0.6 * rng.normal(0.0, 0.04 * z)  # AR(1): persists from frame to frame
        tracks = tracker.update([detection(1.5 + rng.normal(0, 0.1), z + bias, box2d)], 0.1 * k,
                                image=image if with_images else None, camera_matrix=P,
                                image_size=(image.shape[1], image.shape[0]))  # the image's edge either way
        if k >= 10 and tracks:
            errors.append(abs(tracks[0].velocity[2] - vz))
    return np.array(errors)


def test_the_box_flow_makes_a_closing_cars_velocity_better():
    """The same drives (8) with and without the images: the mean of the drives' median range-rate
    errors falls by 40 % or more (measured: 57 %); with no listed class the images change nothing."""
    config = TrackerConfig(flow=FLAT)
    with_images, without = [], []
    for seed in range(8):
        with_images.append(np.median(closing_car_velocity_errors(config, True, seed)))
        without.append(np.median(closing_car_velocity_errors(config, False, seed)))
    assert np.mean(with_images) < 0.6 * np.mean(without), (with_images, without)
    off = dataclasses.replace(config, flow_classes=())
    np.testing.assert_allclose(closing_car_velocity_errors(off, True, 0), closing_car_velocity_errors(config, False, 0))


def test_the_tracker_counts_its_flow_updates_and_forgets_key_frames_on_a_new_camera():
    rng = np.random.default_rng(1)
    tracker = Tracker(TrackerConfig(flow=FLAT))
    counts = []
    for k in range(6):
        image, box2d = render(0.5, 30.0 - 1.0 * k, rng)
        tracker.update([detection(0.5, 30.0 - 1.0 * k, box2d)], 0.1 * k, image=image, camera_matrix=P)
        counts.append((tracker.stats.flow_tried, tracker.stats.flow_updates))
    assert counts[0] == (0, 0)  # the first frame is the newborn track's key frame
    assert all(tried == 1 and used == 1 for tried, used in counts[1:]), counts
    # Another camera (its matrix or its image size): nothing to compare with, no error.
    image, box2d = render(0.5, 24.0, rng)
    other = P.copy()
    other[0, 0] *= 1.1
    tracker.update([detection(0.5, 24.0, box2d)], 0.6, image=image, camera_matrix=other)
    assert tracker.stats.flow_tried == 0
    tracker.update([detection(0.5, 23.5, box2d)], 0.7, image=cv2.resize(image, (320, 120)), camera_matrix=other)
    assert tracker.stats.flow_tried == 0
    # Frames without an image: the key frames are dropped, the tracks go on.
    tracks = tracker.update([detection(0.5, 23.0, box2d)], 0.8)
    assert tracks and tracker.stats.flow_tried == 0
    with pytest.raises(ValueError, match="camera_matrix"):
        tracker.update([detection(0.5, 22.0, box2d)], 0.9, image=image)
