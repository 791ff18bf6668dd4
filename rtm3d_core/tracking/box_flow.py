"""How far a track's 3D box moved between two frames, from the optical flow of its own pixels: a
measurement of its velocity that does not come from the network's depth.

Why: the velocity along the viewing ray is what a monocular tracker knows worst. From the network's
depth it is the difference of two noisy depths (the shipped model's cars: 2-4 % of the range each,
errors persisting over frames), so a filter needs seconds of track to know it to 1 m/s. The pixels
of the object itself say much more: as it comes nearer its image grows, and how much can be measured
to a fraction of a percent.

How: corners inside the earlier frame's 2D box, tracked by pyramidal Lucas-Kanade flow into the later
frame (from where the two 2D boxes say they went; checked forwards and backwards). Each corner is put
on the track's 3D box: its viewing ray meets the box's nearest face, which gives it a depth. Corners
that miss the box are background and dropped, and so are those whose ray meets another detection's
box first (an occluder: a car passing in front would lend its motion). The translation t of the box
that best maps those 3D points onto where the flow found them (the camera's rotation between the
frames applied first, when known) is fitted by Gauss-Newton with Huber weights; its covariance comes
from the residuals. The depths set the scale of t: a box 3 % too far gives a t 3 % too long, and a car
is not a box (BoxFlowConfig.behind_face_m). The tracker uses t's depth component
(rtm3d_core.tracking.tracker).

A 2D similarity fit (one scale for the whole patch, the ratio of the depths) was tried first and
rejected: the side of a car seen at an angle spans metres of depth in a few pixels, and its parallax
read as growth (tuning drives: a car parked 4 m to the side at 25-40 m "closed" at twice the ego's
speed).

It fails, and says so by returning nothing, on small or textureless patches, when too few corners
land on the box or survive the flow checks, or when the fit explains too few of them. The remaining
outliers are left to the tracker's gate.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Optional, Tuple

import cv2
import numpy as np

from rtm3d_core.core.geometry import box_keypoints, project_points, rotation_y_matrix


@dataclass(frozen=True)
class BoxFlowConfig:
    """How the flow of a box is measured (pixels of the image given unless said otherwise)."""

    min_box_pixels: float = 10.0  # the earlier 2D box's shorter side; smaller boxes are not measured
    # The patch is resized so that the box's longer side is this many pixels (within the bounds below):
    # a near car moves tens of pixels between frames, more than the flow's pyramid follows, and a far
    # one is too small for the corner detector's window.
    box_pixels: float = 64.0
    resize_bounds: Tuple[float, float] = (0.25, 2.0)
    margin: float = 0.25  # of the box's longer side, plus 8 px, around both 2D boxes: where the flow may go
    inset: float = 0.125  # of each side, trimmed from the box for the corners (its edges are background)
    max_corners: int = 50
    corner_quality: float = 0.01  # cv2.goodFeaturesToTrack's qualityLevel
    flow_window: int = 9  # pixels of the resized patch, Lucas-Kanade window
    flow_levels: int = 2  # pyramid levels above the patch
    # A corner flowed forwards and back must land this close (pixels of the image where the patch is
    # enlarged: an enlarged patch has no more detail than the image; else of the patch).
    forward_backward_px: float = 0.3
    huber_px: float = 0.5  # residuals beyond this (same pixels) weigh less in the fit
    min_points: int = 6
    min_inlier_share: float = 0.5  # of the points, with a residual under 3 huber_px
    residual_floor_px: float = 0.1  # the residual sigma is at least this (Lucas-Kanade's subpixel floor)
    iterations: int = 6
    max_displacement_m: float = 5.0  # a fitted translation longer than this is not believed
    # A car is not a box: its cabin and windows, where most corners are, sit behind the box's faces. The
    # corners' depths are taken this far behind where their rays enter the box. Measured on the tuning
    # drives with the labelled boxes (cars within 40 m, not occluded): the fitted closing speed was 3-7 %
    # short with 0 (a depth too small shrinks the fitted motion as its square), 1-5 % with 0.5 m.
    behind_face_m: float = 0.5


@dataclass(frozen=True)
class BoxFlow:
    """The fitted translation [3] of the box (later camera frame, metres), its covariance [3, 3] and how
    many points the fit used."""

    translation: np.ndarray
    covariance: np.ndarray
    points: int


def to_gray(image: np.ndarray) -> np.ndarray:
    """An 8-bit single-channel view of a BGR or gray image (what the flow runs on)."""
    image = np.asarray(image)
    if image.ndim == 3 and image.shape[2] == 3:
        image = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
    elif image.ndim == 3 and image.shape[2] == 1:
        image = image[:, :, 0]
    if image.ndim != 2:
        raise ValueError(f"image must be HxW or HxWx3, got shape {image.shape}")
    if image.dtype != np.uint8:
        image = np.clip(image, 0, 255).astype(np.uint8)
    return image


def ray_box_depths(P: np.ndarray, pixels: np.ndarray, location: np.ndarray, dimensions: np.ndarray,
                   rotation_y: float, behind_face: float = 0.0) -> np.ndarray:
    """[M, 3] camera-frame points ``behind_face`` metres along the viewing rays of ``pixels`` [M, 2]
    (through P [3, 4]) past where they enter the box (KITTI: bottom-face centre ``location``, (h, w, l),
    rotation_y); NaN rows for rays that miss it."""
    centre = camera_centre(P)
    rays = np.linalg.solve(P[:, :3], np.column_stack([pixels, np.ones(len(pixels))]).T).T  # [M, 3]
    h, w, length = dimensions
    R = rotation_y_matrix(rotation_y)  # box -> camera: box x along the heading (length), z across (width)
    box_centre = np.asarray(location, np.float64) - np.array([0.0, 0.5 * h, 0.0])
    origin = R.T @ (centre - box_centre)
    direction = rays @ R  # R^T applied to each ray
    half = np.array([0.5 * length, 0.5 * h, 0.5 * w])
    with np.errstate(divide="ignore", invalid="ignore"):
        t1 = (-half - origin) / direction
        t2 = (half - origin) / direction
    near = np.nanmax(np.minimum(t1, t2), axis=1)
    far = np.nanmin(np.maximum(t1, t2), axis=1)
    hit = (near <= far) & (near > 0.0)
    length_along = np.where(hit, near, 0.0) + behind_face / np.linalg.norm(rays, axis=1)
    points = centre + length_along[:, None] * rays
    points[~hit] = np.nan
    return points


def camera_centre(P: np.ndarray) -> np.ndarray:
    """[3] the centre of the camera P [3, 4]."""
    return -np.linalg.solve(P[:, :3], P[:, 3])


# A corner is hidden when another box's surface is at least this much nearer along its ray than its own.
OCCLUSION_MARGIN_M = 0.3


def fit_translation(P: np.ndarray, points: np.ndarray, seen: np.ndarray, rotation: np.ndarray,
                    config: BoxFlowConfig, pixel_sigma_floor: float, huber_px: float):
    """(t [3], covariance [3, 3], inlier mask [M]) of the translation mapping ``rotation @ points`` onto
    the pixels ``seen`` [M, 2] through P, or None if the fit is degenerate or explains too few points."""
    X = points @ rotation.T
    t = np.zeros(3)
    M, p4 = P[:, :3], P[:, 3]
    for _ in range(config.iterations):
        Y = X + t
        uvw = Y @ M.T + p4
        uv = uvw[:, :2] / uvw[:, 2:3]
        r = (seen - uv).reshape(-1)
        # d(u, v)/dY = (M_row - u M_2) / w per point; dY/dt = I.
        J = ((M[None, :2, :] - uv[:, :, None] * M[None, 2:3, :]) / uvw[:, 2, None, None]).reshape(-1, 3)
        norm = np.abs(r)
        weight = np.where(norm <= huber_px, 1.0, huber_px / np.maximum(norm, 1e-12))
        JtW = J.T * weight
        try:
            step = np.linalg.solve(JtW @ J, JtW @ r)
        except np.linalg.LinAlgError:
            return None
        t = t + step
        if np.abs(step).max() < 1e-5:
            break
    Y = X + t
    uvw = Y @ M.T + p4
    residual = seen - uvw[:, :2] / uvw[:, 2:3]
    inlier = np.all(np.abs(residual) <= 3.0 * huber_px, axis=1)
    n = int(inlier.sum())
    if n < config.min_points or n < config.min_inlier_share * len(points) or not np.isfinite(t).all():
        return None
    uv = uvw[inlier, :2] / uvw[inlier, 2:3]
    J = ((M[None, :2, :] - uv[:, :, None] * M[None, 2:3, :]) / uvw[inlier, 2, None, None]).reshape(-1, 3)
    sigma = max(pixel_sigma_floor, float(np.sqrt(np.sum(residual[inlier] ** 2) / max(2 * n - 3, 1))))
    try:
        covariance = sigma ** 2 * np.linalg.inv(J.T @ J)
    except np.linalg.LinAlgError:
        return None
    return t, covariance, inlier


@dataclass(frozen=True)
class Patch:
    """The two images' crop around both 2D boxes, resized by ``scale``: patch pixel = (image pixel -
    origin) * scale. ``box`` / ``box_now`` are the two 2D boxes in patch pixels."""

    before: np.ndarray
    after: np.ndarray
    origin: np.ndarray
    scale: float
    box: np.ndarray
    box_now: np.ndarray

    def to_image(self, pixels: np.ndarray) -> np.ndarray:
        return pixels / self.scale + self.origin


def cut_patch(previous: np.ndarray, current: np.ndarray, box2d: np.ndarray, box2d_now: Optional[np.ndarray],
              config: BoxFlowConfig) -> Optional[Patch]:
    """The patch both boxes are in, resized so that the earlier box is about config.box_pixels long;
    None for a non-finite or too small box."""
    H, W = previous.shape
    box = np.asarray(box2d, dtype=np.float64)
    box_now = box if box2d_now is None else np.asarray(box2d_now, dtype=np.float64)
    if not (np.isfinite(box).all() and np.isfinite(box_now).all()):
        return None
    x0, y0, x1, y1 = max(box[0], 0.0), max(box[1], 0.0), min(box[2], W - 1.0), min(box[3], H - 1.0)
    w, h = x1 - x0, y1 - y0
    if min(w, h) < config.min_box_pixels:
        return None
    m = config.margin * max(w, h) + 8.0
    X0, Y0 = int(max(0.0, min(x0, box_now[0]) - m)), int(max(0.0, min(y0, box_now[1]) - m))
    X1, Y1 = int(min(float(W), max(x1, box_now[2]) + m)), int(min(float(H), max(y1, box_now[3]) + m))
    if X1 - X0 < 8 or Y1 - Y0 < 8:
        return None
    before, after = previous[Y0:Y1, X0:X1], current[Y0:Y1, X0:X1]
    f = float(np.clip(config.box_pixels / max(w, h), *config.resize_bounds))
    if f != 1.0:
        size = (max(1, int(round((X1 - X0) * f))), max(1, int(round((Y1 - Y0) * f))))
        interpolation = cv2.INTER_AREA if f < 1.0 else cv2.INTER_LINEAR
        before = cv2.resize(before, size, interpolation=interpolation)
        after = cv2.resize(after, size, interpolation=interpolation)
    origin = np.array([X0, Y0], dtype=np.float64)
    return Patch(before, after, origin, f, np.concatenate([(np.array([x0, y0]) - origin) * f,
                                                          (np.array([x1, y1]) - origin) * f]),
                 np.concatenate([(box_now[:2] - origin) * f, (box_now[2:] - origin) * f]))


def visible_on_box(P: np.ndarray, pixels: np.ndarray, location: np.ndarray, dimensions: np.ndarray,
                   rotation_y: float, occluders: Optional[np.ndarray], behind_face: float):
    """(points [M, 3], mask [M]): where the rays of ``pixels`` meet the box, and which of them no occluder
    box meets first (by more than OCCLUSION_MARGIN_M)."""
    points = ray_box_depths(P, pixels, location, dimensions, rotation_y, behind_face)
    visible = np.isfinite(points).all(axis=1)
    if occluders is None or not len(occluders) or not visible.any():
        return points, visible
    centre = camera_centre(P)
    depth = np.where(visible, np.linalg.norm(points - centre, axis=1), np.inf)
    for other in _possible_occluders(P, pixels[visible], np.asarray(occluders, np.float64).reshape(-1, 7),
                                     float(depth[visible].max())):
        hit = ray_box_depths(P, pixels, other[:3], other[3:6], float(other[6]))
        nearer = np.isfinite(hit).all(axis=1)
        nearer[nearer] = np.linalg.norm(hit[nearer] - centre, axis=1) < depth[nearer] - OCCLUSION_MARGIN_M
        visible &= ~nearer
    return points, visible


def _possible_occluders(P: np.ndarray, pixels: np.ndarray, boxes: np.ndarray, farthest: float) -> np.ndarray:
    """The rows of ``boxes`` [M, 7] whose projection overlaps the pixels' bounding box and whose nearest
    corner is nearer than ``farthest`` (the others cannot hide any of the pixels): ray-casting every box of
    a busy frame against every corner costs milliseconds a car, this a few tens of microseconds."""
    corners = box_keypoints(boxes[:, :3], boxes[:, 3:6], boxes[:, 6])[:, :8]  # [M, 8, 3]
    uv, depth = project_points(P, corners)
    in_front = (depth > 0.1).all(axis=1)  # a box reaching behind the camera: keep it, to be safe
    lo, hi = pixels.min(axis=0), pixels.max(axis=0)
    with np.errstate(invalid="ignore"):
        overlaps = (uv[..., 0].max(axis=1) >= lo[0]) & (uv[..., 0].min(axis=1) <= hi[0]) \
            & (uv[..., 1].max(axis=1) >= lo[1]) & (uv[..., 1].min(axis=1) <= hi[1])
    near = np.linalg.norm(corners - camera_centre(P), axis=2).min(axis=1) < farthest
    return boxes[near & (overlaps | ~in_front)]


def flow_corners(patch: Patch, corners: np.ndarray, config: BoxFlowConfig):
    """(where the corners [M, 1, 2] went in the later patch, which survived the forward-backward check),
    the flow started from where the two 2D boxes say they went."""
    b, n = patch.box, patch.box_now
    scale = float(np.sqrt(max((n[2] - n[0]) * (n[3] - n[1]), 1e-6) / max((b[2] - b[0]) * (b[3] - b[1]), 1e-6)))
    scale = float(np.clip(scale, 0.7, 1.4))
    shift = 0.5 * (n[:2] + n[2:]) - scale * 0.5 * (b[:2] + b[2:])
    window, flags = (config.flow_window, config.flow_window), cv2.OPTFLOW_USE_INITIAL_FLOW
    moved, found, _ = cv2.calcOpticalFlowPyrLK(patch.before, patch.after, corners,
                                               (corners * scale + shift).astype(np.float32), winSize=window,
                                               maxLevel=config.flow_levels, flags=flags)
    back, found_back, _ = cv2.calcOpticalFlowPyrLK(patch.after, patch.before, moved,
                                                   ((moved - shift) / scale).astype(np.float32), winSize=window,
                                                   maxLevel=config.flow_levels, flags=flags)
    # In the image's pixels where the patch was enlarged (it has no more detail), the patch's where shrunk.
    limit = config.forward_backward_px * max(1.0, patch.scale)
    ok = (found[:, 0] == 1) & (found_back[:, 0] == 1) & (np.linalg.norm((back - corners)[:, 0], axis=1) < limit)
    return moved, ok


def _interior_mask(patch: Patch, P: np.ndarray, location: np.ndarray, dimensions: np.ndarray, rotation_y: float,
                   config: BoxFlowConfig) -> Optional[np.ndarray]:
    """Where the corners may be in the patch: inside the 3D box's projected outline shrunk by half a flow
    window, so that no window straddles the object's edge (the background there does not move with it),
    and inside the earlier 2D box trimmed by config.inset."""
    shape, b = patch.before.shape, patch.box
    pw, ph = b[2] - b[0], b[3] - b[1]
    mask = np.zeros(shape, np.uint8)
    mask[int(b[1] + config.inset * ph):int(b[3] - config.inset * ph),
         int(b[0] + config.inset * pw):int(b[2] - config.inset * pw)] = 255
    corners = box_keypoints(location, dimensions, rotation_y)[0, :8]
    uv, depth = project_points(np.asarray(P, np.float64), corners)
    if not (depth > 0.1).all():
        return mask  # a box reaching behind the camera has no outline to trust: the 2D box alone
    outline = np.zeros(shape, np.uint8)
    hull = cv2.convexHull(np.round((uv - patch.origin) * patch.scale * 16.0).astype(np.int32).reshape(-1, 1, 2))
    cv2.fillConvexPoly(outline, hull, 255, cv2.LINE_8, 4)
    half = config.flow_window // 2 + 1
    outline = cv2.erode(outline, np.ones((2 * half + 1, 2 * half + 1), np.uint8))
    mask &= outline
    return mask if mask.any() else None


def measure_box_flow(previous: np.ndarray, current: np.ndarray, P: np.ndarray, box2d: np.ndarray,
                     box2d_now: Optional[np.ndarray], location: np.ndarray, dimensions: np.ndarray,
                     rotation_y: float, rotation: Optional[np.ndarray] = None,
                     occluders: Optional[np.ndarray] = None,
                     config: BoxFlowConfig = BoxFlowConfig()) -> Optional[BoxFlow]:
    """The translation of the 3D box (``location``, ``dimensions``, ``rotation_y`` in the earlier frame's
    camera) from the gray image ``previous`` to the gray image ``current`` (same size, same camera P),
    its 2D box ``box2d`` in the earlier image and ``box2d_now`` (if known) in the later one; ``rotation``
    turns the earlier camera frame into the later one's axes (None: the same axes). ``occluders`` [M, 7]
    (x, y, z, h, w, l, rotation_y rows, the earlier frame's other boxes) hide the corners whose rays meet
    them before this box. None when it cannot be told."""
    P = np.asarray(P, np.float64)
    patch = cut_patch(previous, current, box2d, box2d_now, config)
    if patch is None:
        return None
    mask = _interior_mask(patch, P, location, dimensions, rotation_y, config)
    if mask is None:
        return None
    b = patch.box
    corners = cv2.goodFeaturesToTrack(patch.before, config.max_corners, config.corner_quality,
                                      max(2.0, min(b[2] - b[0], b[3] - b[1]) / 12.0), mask=mask, blockSize=3)
    if corners is None or len(corners) < config.min_points:
        return None
    points, visible = visible_on_box(P, patch.to_image(corners[:, 0].astype(np.float64)), location, dimensions,
                                     rotation_y, occluders, config.behind_face_m)
    if visible.sum() < config.min_points:
        return None
    corners, points = corners[visible], points[visible]
    moved, ok = flow_corners(patch, corners, config)
    if ok.sum() < config.min_points:
        return None
    image_px = 1.0 / min(patch.scale, 1.0)  # one patch pixel in image pixels where the patch was shrunk
    fit = fit_translation(P, points[ok], patch.to_image(moved[ok, 0].astype(np.float64)),
                          np.eye(3) if rotation is None else np.asarray(rotation, np.float64), config,
                          config.residual_floor_px * image_px, config.huber_px * image_px)
    if fit is None:
        return None
    t, covariance, inlier = fit
    if not np.linalg.norm(t) <= config.max_displacement_m:
        return None
    return BoxFlow(translation=t, covariance=covariance, points=int(inlier.sum()))
