"""Box geometry in KITTI's rectified camera frame.

Conventions (KITTI object benchmark): x right, y down, z forward; a box's ``location`` is the centre
of its *bottom* face; ``dimensions`` are (h, w, l); ``rotation_y`` turns the box about the camera's
y axis, 0 meaning the box's length points along +x. ``alpha`` is the observation angle: rotation_y
minus the azimuth of the ray from the camera to the box centre.

The 9 keypoints follow the paper's ``Cor`` matrix: 0-3 the bottom face, 4-7 the top face in the same
order, 8 the 3D centre. In the object frame (x along l, z along w) the bottom corners are
(+l/2, +w/2), (+l/2, -w/2), (-l/2, -w/2), (-l/2, +w/2), so the *front* face (heading +x) is
keypoints 0, 1, 4, 5.

Everything is vectorised over N boxes and projects with the full 3x4 P: KITTI's P2 has a non-zero
fourth column (the colour camera is offset from the reference camera).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Optional, Tuple, Union

import numpy as np

ArrayLike = Union[np.ndarray, float]

# Unit object-frame coordinates of the 9 keypoints, scaled per axis by (l, h, w).
# Columns: x (times l), y (times h), z (times w).
KEYPOINT_UNIT = np.array(
    [
        [0.5, 0.0, 0.5],
        [0.5, 0.0, -0.5],
        [-0.5, 0.0, -0.5],
        [-0.5, 0.0, 0.5],
        [0.5, -1.0, 0.5],
        [0.5, -1.0, -0.5],
        [-0.5, -1.0, -0.5],
        [-0.5, -1.0, 0.5],
        [0.0, -0.5, 0.0],
    ],
    dtype=np.float64,
)
NUM_KEYPOINTS = 9
FRONT_FACE = (0, 1, 5, 4)
# The 12 edges of the box as corner index pairs: bottom ring, top ring, verticals.
BOX_EDGES = np.array(
    [[0, 1], [1, 2], [2, 3], [3, 0], [4, 5], [5, 6], [6, 7], [7, 4], [0, 4], [1, 5], [2, 6], [3, 7]]
)
# Keypoint permutation under a horizontal mirror with rotation_y -> pi - rotation_y: the mirrored
# corner k of the original box is corner MIRROR_PERMUTATION[k] of the flipped box.
MIRROR_PERMUTATION = np.array([1, 0, 3, 2, 5, 4, 7, 6, 8])


def wrap_angle(angle: ArrayLike) -> np.ndarray:
    """Wrap angles to [-pi, pi)."""
    a = np.asarray(angle, dtype=np.float64)
    return (a + np.pi) % (2.0 * np.pi) - np.pi


def ray_azimuth(location: np.ndarray) -> np.ndarray:
    """Azimuth of the ray through a box centre, measured like rotation_y (atan2(x, z))."""
    location = np.asarray(location, dtype=np.float64)
    return np.arctan2(location[..., 0], location[..., 2])


def rotation_y_to_alpha(rotation_y: ArrayLike, location: np.ndarray) -> np.ndarray:
    """Observation angle alpha from the global yaw, wrapped to [-pi, pi)."""
    return wrap_angle(np.asarray(rotation_y, dtype=np.float64) - ray_azimuth(location))


def alpha_to_rotation_y(alpha: ArrayLike, location: np.ndarray) -> np.ndarray:
    """Global yaw from the observation angle, wrapped to [-pi, pi)."""
    return wrap_angle(np.asarray(alpha, dtype=np.float64) + ray_azimuth(location))


def rotation_y_matrix(rotation_y: ArrayLike) -> np.ndarray:
    """Rotation matrices about the camera y axis, shape [..., 3, 3]."""
    ry = np.asarray(rotation_y, dtype=np.float64)
    c, s = np.cos(ry), np.sin(ry)
    zero, one = np.zeros_like(ry), np.ones_like(ry)
    return np.stack(
        [np.stack([c, zero, s], -1), np.stack([zero, one, zero], -1), np.stack([-s, zero, c], -1)], -2
    )


def object_keypoints(dimensions: np.ndarray) -> np.ndarray:
    """The 9 keypoints in the object frame (before rotation), shape [N, 9, 3]."""
    d = np.asarray(dimensions, dtype=np.float64).reshape(-1, 3)
    scale = d[:, [2, 0, 1]]  # (l, h, w) for the (x, y, z) axes
    return KEYPOINT_UNIT[None, :, :] * scale[:, None, :]


def box_keypoints(location: np.ndarray, dimensions: np.ndarray, rotation_y: ArrayLike) -> np.ndarray:
    """The 9 keypoints in the camera frame, shape [N, 9, 3]."""
    loc = np.asarray(location, dtype=np.float64).reshape(-1, 3)
    rot = rotation_y_matrix(np.asarray(rotation_y, dtype=np.float64).reshape(-1))
    return np.einsum("nij,nkj->nki", rot, object_keypoints(dimensions)) + loc[:, None, :]


def project_points(P: np.ndarray, points: np.ndarray) -> Tuple[np.ndarray, np.ndarray]:
    """Project camera-frame points [..., 3] with the full 3x4 P: (pixels [..., 2], depth [...]).

    ``depth`` is the third homogeneous coordinate, which is positive in front of the camera.
    """
    P = np.asarray(P, dtype=np.float64)
    pts = np.asarray(points, dtype=np.float64)
    q = pts @ P[:, :3].T + P[:, 3]
    depth = q[..., 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        uv = q[..., :2] / depth[..., None]
    return uv, depth


def project_keypoints(
    P: np.ndarray, location: np.ndarray, dimensions: np.ndarray, rotation_y: ArrayLike
) -> np.ndarray:
    """Pixel positions of the 9 keypoints of each box, shape [N, 9, 2]."""
    return project_points(P, box_keypoints(location, dimensions, rotation_y))[0]


def projected_box2d(
    P: np.ndarray,
    location: np.ndarray,
    dimensions: np.ndarray,
    rotation_y: ArrayLike,
    image_size: Optional[Tuple[int, int]] = None,
    near: float = 0.1,
) -> np.ndarray:
    """Axis-aligned 2D box (x1, y1, x2, y2) around each projected 3D box, shape [N, 4].

    Edges crossing the plane z = ``near`` are cut there, so a box partly behind the camera still
    gets the 2D extent of its visible part. With ``image_size`` = (w, h) the box is clipped to the
    image, the way KITTI's labels are. A box wholly behind the camera gets NaN.
    """
    corners = box_keypoints(location, dimensions, rotation_y)[:, :8]  # [N, 8, 3]
    n = corners.shape[0]
    a = corners[:, BOX_EDGES[:, 0]]
    b = corners[:, BOX_EDGES[:, 1]]
    za, zb = a[..., 2], b[..., 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (near - za) / (zb - za)
    crosses = (za - near) * (zb - near) < 0
    cut = a + np.clip(np.nan_to_num(t), 0.0, 1.0)[..., None] * (b - a)
    pts = np.concatenate([corners, cut], axis=1)  # [N, 20, 3]
    valid = np.concatenate([corners[..., 2] >= near, crosses], axis=1)
    uv, _ = project_points(P, pts)
    out = np.full((n, 4), np.nan)
    any_valid = valid.any(axis=1)
    if any_valid.any():
        # Invalid (and NaN) points can neither be the minimum nor the maximum: +-inf in their place,
        # then plain min/max (np.nanmin/nanmax cost 4x as much on these small arrays).
        ok = valid[any_valid] & np.isfinite(uv[any_valid]).all(-1)
        xv, yv = uv[any_valid, :, 0], uv[any_valid, :, 1]
        out[any_valid] = np.stack(
            [np.where(ok, xv, np.inf).min(1), np.where(ok, yv, np.inf).min(1),
             np.where(ok, xv, -np.inf).max(1), np.where(ok, yv, -np.inf).max(1)], axis=1)
    if image_size is not None:
        w, h = image_size
        out[:, [0, 2]] = np.clip(out[:, [0, 2]], 0.0, w - 1.0)
        out[:, [1, 3]] = np.clip(out[:, [1, 3]], 0.0, h - 1.0)
    return out


def backproject(P: np.ndarray, uv: np.ndarray, depth: ArrayLike) -> np.ndarray:
    """Camera-frame points [N, 3] whose projection with P is ``uv`` [N, 2] at camera-z ``depth``.

    Works for any 3x4 P with an invertible left block (not only KITTI's [K | t] layout).
    """
    P = np.asarray(P, dtype=np.float64)
    uv = np.asarray(uv, dtype=np.float64).reshape(-1, 2)
    z = np.asarray(depth, dtype=np.float64).reshape(-1)
    m_inv = np.linalg.inv(P[:, :3])
    ray = np.concatenate([uv, np.ones((uv.shape[0], 1))], axis=1) @ m_inv.T  # X = s*ray - off
    off = m_inv @ P[:, 3]
    with np.errstate(divide="ignore", invalid="ignore"):
        s = (z + off[2]) / ray[:, 2]
    return s[:, None] * ray - off[None, :]


def mirror_projection(P: np.ndarray, image_width: int) -> np.ndarray:
    """P of the horizontally mirrored image (u -> W - 1 - u) for the mirrored scene (x -> -x).

    Mirroring both the image and the world keeps the projection consistent: with S = diag(-1,1,1)
    and F the pixel flip, P' = F P diag(S, 1).
    """
    P = np.asarray(P, dtype=np.float64)
    flip_pixels = np.array([[-1.0, 0.0, image_width - 1.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])
    flip_world = np.diag([-1.0, 1.0, 1.0, 1.0])
    return flip_pixels @ P @ flip_world


@dataclass
class Boxes3D:
    """N 3D boxes with named fields (KITTI camera frame). Arrays are float64."""

    location: np.ndarray  # [N, 3] bottom-face centre
    dimensions: np.ndarray  # [N, 3] (h, w, l)
    rotation_y: np.ndarray  # [N]

    def __post_init__(self) -> None:
        self.location = np.asarray(self.location, dtype=np.float64).reshape(-1, 3)
        self.dimensions = np.asarray(self.dimensions, dtype=np.float64).reshape(-1, 3)
        self.rotation_y = np.asarray(self.rotation_y, dtype=np.float64).reshape(-1)
        n = len(self.location)
        if len(self.dimensions) != n or len(self.rotation_y) != n:
            raise ValueError(
                f"Boxes3D fields disagree in length: location {n}, dimensions {len(self.dimensions)}, "
                f"rotation_y {len(self.rotation_y)}"
            )

    @classmethod
    def empty(cls) -> "Boxes3D":
        return cls(np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0))

    def __len__(self) -> int:
        return len(self.location)

    def __getitem__(self, index) -> "Boxes3D":
        if isinstance(index, (int, np.integer)):
            index = [index]
        return Boxes3D(self.location[index], self.dimensions[index], self.rotation_y[index])

    @property
    def center(self) -> np.ndarray:
        """Geometric centre of each box, [N, 3] (bottom centre raised by h/2; y points down)."""
        c = self.location.copy()
        c[:, 1] -= self.dimensions[:, 0] / 2.0
        return c

    def alpha(self) -> np.ndarray:
        return rotation_y_to_alpha(self.rotation_y, self.location)

    def keypoints(self) -> np.ndarray:
        return box_keypoints(self.location, self.dimensions, self.rotation_y)

    def project(self, P: np.ndarray) -> np.ndarray:
        return project_keypoints(P, self.location, self.dimensions, self.rotation_y)

    def box2d(self, P: np.ndarray, image_size: Optional[Tuple[int, int]] = None) -> np.ndarray:
        return projected_box2d(P, self.location, self.dimensions, self.rotation_y, image_size)

    def mirrored(self) -> "Boxes3D":
        """The boxes of the horizontally mirrored scene (x -> -x, rotation_y -> pi - rotation_y)."""
        loc = self.location.copy()
        loc[:, 0] = -loc[:, 0]
        return Boxes3D(loc, self.dimensions.copy(), wrap_angle(np.pi - self.rotation_y))
