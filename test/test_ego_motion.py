"""The camera's pose from odometry (rtm3d_ros.ego_motion): the mount's composition, interpolation between
messages, extrapolation and its limits, and the resets. No DDS, no messages: OdometryPose values."""
from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from msg_adapters.odometry import OdometryPose
from rtm3d_ros.ego_motion import (
    DEFAULT_CAMERA_MOUNT,
    EgoMotion,
    EgoStatus,
    describe_ego,
    interpolate_pose,
    mount_transform,
)


def _pose(x=0.0, y=0.0, z=0.0, yaw=0.0) -> np.ndarray:
    """world_from_base of a body at (x, y, z) turned by ``yaw`` about the world's z (up)."""
    T = np.eye(4)
    T[:3, :3] = Rotation.from_euler("z", yaw).as_matrix()
    T[:3, 3] = (x, y, z)
    return T


def _odom(stamp, T, child="base_link", frame="odom") -> OdometryPose:
    return OdometryPose(float(stamp), T, frame, child)


def test_the_default_mount_is_a_forward_looking_optical_frame():
    """Optical z (forward) is the body's x, optical x (right) its -y, optical y (down) its -z."""
    assert DEFAULT_CAMERA_MOUNT == pytest.approx((0.0, 0.0, 0.0, -math.pi / 2, 0.0, -math.pi / 2))
    R = mount_transform(DEFAULT_CAMERA_MOUNT)[:3, :3]
    np.testing.assert_allclose(R @ [0.0, 0.0, 1.0], [1.0, 0.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(R @ [1.0, 0.0, 0.0], [0.0, -1.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(R @ [0.0, 1.0, 0.0], [0.0, 0.0, -1.0], atol=1e-12)
    with pytest.raises(ValueError, match="six finite"):
        mount_transform([0.0, 1.0])
    with pytest.raises(ValueError, match="six finite"):
        mount_transform([0.0] * 5 + [math.inf])


def test_a_mount_composes_with_the_odometry_into_world_from_camera():
    """Camera 1.5 m ahead of and 1.2 m above base_link, pitched down 0.1 rad, on a body at (10, 5) facing
    +y (yaw pi/2): the camera sits at (10, 6.5, 1.2), looks along +y and a little down."""
    mount = [1.5, 0.0, 1.2, -math.pi / 2, 0.0, -math.pi / 2]
    pitched = mount_transform(mount)
    pitch = np.eye(4)
    pitch[:3, :3] = Rotation.from_euler("y", 0.1).as_matrix()  # about the body's y: nose down
    pitched = pitch @ pitched
    pitched[:3, 3] = (1.5, 0.0, 1.2)
    rpy = Rotation.from_matrix(pitched[:3, :3]).as_euler("xyz")
    ego = EgoMotion(camera_mount=[1.5, 0.0, 1.2, *rpy])
    ego.add(_odom(1.0, _pose(10.0, 5.0, 0.0, math.pi / 2)))
    got = ego.pose_at(1.0, "camera_optical_frame")
    assert got.status == EgoStatus.OK and got.gap_s == 0.0
    np.testing.assert_allclose(got.pose[:3, 3], [10.0, 6.5, 1.2], atol=1e-9)
    forward = got.pose[:3, :3] @ [0.0, 0.0, 1.0]
    np.testing.assert_allclose(forward, [0.0, math.cos(0.1), -math.sin(0.1)], atol=1e-9)
    np.testing.assert_allclose(got.pose, _pose(10.0, 5.0, 0.0, math.pi / 2) @ pitched, atol=1e-12)
    # Odometry of the camera's own frame is used as it is: no mount.
    own = EgoMotion(camera_mount=mount)
    own.add(_odom(1.0, _pose(1.0, 2.0, 3.0), child="camera_optical_frame"))
    np.testing.assert_allclose(own.pose_at(1.0, "camera_optical_frame").pose, _pose(1.0, 2.0, 3.0))


def test_a_stamp_between_two_messages_interpolates():
    ego = EgoMotion()
    ego.add(_odom(2.0, _pose(0.0, 0.0, 0.0, 0.0)))
    ego.add(_odom(2.1, _pose(1.0, 0.2, 0.0, 0.1)))
    got = ego.pose_at(2.075, "camera")
    base = got.pose @ np.linalg.inv(mount_transform(DEFAULT_CAMERA_MOUNT))
    np.testing.assert_allclose(base[:3, 3], [0.75, 0.15, 0.0], atol=1e-9)
    assert Rotation.from_matrix(base[:3, :3]).as_euler("xyz")[2] == pytest.approx(0.075)
    assert got.status == EgoStatus.OK and got.gap_s == pytest.approx(-0.025)
    # the two-pose formula itself: both ends are exact
    np.testing.assert_allclose(interpolate_pose(0.0, _pose(1.0), 1.0, _pose(2.0, yaw=0.4), 1.0), _pose(2.0, yaw=0.4),
                               atol=1e-12)


def test_far_stamps_extrapolate_then_go_stale_then_have_no_pose():
    ego = EgoMotion(camera_mount=[0.0] * 6)  # camera = body, for readable numbers
    for k in range(5):  # 10 m/s along x, turning at 0.5 rad/s, 20 Hz
        ego.add(_odom(0.05 * k, _pose(0.5 * k, 0.0, 0.0, 0.025 * k)))
    near = ego.pose_at(0.35, "camera")  # 0.15 s after the last message: extrapolated at constant velocity
    assert near.status == EgoStatus.OK and near.gap_s == pytest.approx(0.15)
    np.testing.assert_allclose(near.pose[:3, 3], [3.5, 0.0, 0.0], atol=1e-9)
    assert Rotation.from_matrix(near.pose[:3, :3]).as_euler("xyz")[2] == pytest.approx(0.175)
    stale = ego.pose_at(0.9, "camera")
    assert stale.status == EgoStatus.STALE and stale.pose is not None
    np.testing.assert_allclose(stale.pose[:3, 3], [9.0, 0.0, 0.0], atol=1e-9)  # still extrapolated, not held
    before = ego.pose_at(-0.1, "camera")  # before the buffer: the same, backwards
    assert before.status == EgoStatus.OK
    np.testing.assert_allclose(before.pose[:3, 3], [-1.0, 0.0, 0.0], atol=1e-9)
    gone = ego.pose_at(1.3, "camera")
    assert gone.pose is None and gone.status == EgoStatus.NONE and gone.gap_s == pytest.approx(1.1)
    assert EgoMotion().pose_at(0.0, "camera").status == EgoStatus.NONE  # no odometry at all
    single = EgoMotion(camera_mount=[0.0] * 6)
    single.add(_odom(5.0, _pose(1.0)))
    np.testing.assert_allclose(single.pose_at(5.1, "camera").pose, _pose(1.0))  # one message: nothing to extrapolate
    assert (value := describe_ego(stale, True, "/odom"))[1] and "extrapolated" in value[0]
    assert describe_ego(gone, True, "/odom")[1].startswith("no odometry on /odom within 1 s")
    assert describe_ego(gone, False, "") == ("off (odom_topic empty): velocities relative to the camera", "")
    assert describe_ego(near, True, "/odom")[1] == ""


def test_the_buffer_keeps_order_drops_old_poses_and_restarts_on_a_new_world():
    ego = EgoMotion(camera_mount=[0.0] * 6, buffer_s=1.0)
    for stamp in (0.0, 0.2, 0.1, 0.3):  # out of order over DDS
        ego.add(_odom(stamp, _pose(10.0 * stamp)))
    np.testing.assert_allclose(ego.pose_at(0.15, "camera").pose[:3, 3], [1.5, 0.0, 0.0], atol=1e-9)
    ego.add(_odom(0.3, _pose(4.0)))  # the same stamp again: the newer message wins
    np.testing.assert_allclose(ego.pose_at(0.3, "camera").pose[:3, 3], [4.0, 0.0, 0.0], atol=1e-9)
    for k in range(4, 20):
        ego.add(_odom(0.1 * k, _pose(k)))
    assert ego.newest_stamp == pytest.approx(1.9) and ego.pose_at(0.85, "camera").gap_s == pytest.approx(-0.05)
    assert ego.pose_at(-0.2, "camera").status == EgoStatus.NONE  # 0.0 to 0.8 were dropped (buffer_s 1)
    assert ego.epoch == 0 and ego.received == 21
    ego.add(_odom(0.0, _pose(0.0)))  # a bag looped: older than the buffer
    assert ego.epoch == 1 and ego.newest_stamp == 0.0
    ego.add(_odom(0.1, _pose(0.0), frame="map"))  # another fixed frame
    assert ego.epoch == 2 and ego.frames == ("map", "base_link")
    with pytest.raises(ValueError):
        EgoMotion(max_extrapolation_s=2.0, max_gap_s=1.0)
