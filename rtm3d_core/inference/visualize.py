"""Pictures people would rather look at: 3D boxes drawn on the image, and a bird's-eye view.

The front face of each box (keypoints 0, 1, 5, 4: the heading side) is drawn with a cross so that
orientation can be read off the picture. The bird's-eye view also draws each detection's 1-sigma
ellipse of its centre's (x, z) from ``Detection.covariance``.
"""
from __future__ import annotations

from pathlib import Path
from typing import Optional, Sequence, Tuple, Union

import cv2
import numpy as np

from rtm3d_core.core.detection import Detection, detections_to_boxes
from rtm3d_core.core.geometry import BOX_EDGES, FRONT_FACE, Boxes3D, box_keypoints, project_points
from rtm3d_core.kitti import read_label

Color = Tuple[int, int, int]
CLASS_COLORS = {
    "Car": (0, 200, 255),
    "Van": (0, 160, 200),
    "Truck": (0, 120, 200),
    "Pedestrian": (60, 220, 60),
    "Person_sitting": (60, 180, 60),
    "Cyclist": (255, 120, 40),
}
DEFAULT_COLOR: Color = (200, 200, 200)
_NEAR = 0.1


def class_color(name: str) -> Color:
    return CLASS_COLORS.get(name, DEFAULT_COLOR)


def _draw_segment(image, P, a, b, color, thickness):
    """Draw the 3D segment a-b, cut at the near plane so boxes partly behind the camera still draw."""
    if a[2] < _NEAR and b[2] < _NEAR:
        return
    if a[2] < _NEAR or b[2] < _NEAR:
        t = (_NEAR - a[2]) / (b[2] - a[2])
        cut = a + t * (b - a)
        a, b = (cut, b) if a[2] < _NEAR else (a, cut)
    uv, _ = project_points(P, np.stack([a, b]))
    if not np.isfinite(uv).all() or np.abs(uv).max() > 1e5:
        return
    p = np.round(uv).astype(int)
    cv2.line(image, tuple(p[0]), tuple(p[1]), color, thickness, cv2.LINE_AA)


def draw_boxes(
    image_bgr: np.ndarray,
    P: np.ndarray,
    boxes: Boxes3D,
    labels: Optional[Sequence[str]] = None,
    colors: Optional[Sequence[Color]] = None,
    thickness: int = 2,
) -> np.ndarray:
    """A copy of the image with each box's 12 edges, a cross on its front face and its label."""
    out = np.ascontiguousarray(image_bgr.copy())
    if len(boxes) == 0:
        return out
    pts = boxes.keypoints()
    for i in range(len(boxes)):
        color = tuple(int(c) for c in (colors[i] if colors is not None else DEFAULT_COLOR))
        corners = pts[i]
        for e0, e1 in BOX_EDGES:
            _draw_segment(out, P, corners[e0], corners[e1], color, thickness)
        f = FRONT_FACE
        _draw_segment(out, P, corners[f[0]], corners[f[2]], color, max(1, thickness - 1))
        _draw_segment(out, P, corners[f[1]], corners[f[3]], color, max(1, thickness - 1))
        if labels is not None and corners[4:8, 2].min() > _NEAR:
            uv, _ = project_points(P, corners[4:8])
            x, y = int(uv[:, 0].min()), int(uv[:, 1].min()) - 4
            cv2.putText(out, labels[i], (max(0, x), max(10, y)), cv2.FONT_HERSHEY_SIMPLEX, 0.45,
                        color, 1, cv2.LINE_AA)
    return out


def draw_keypoints(image_bgr: np.ndarray, keypoints: np.ndarray, confidences: np.ndarray,
                   colors: Sequence[Color], radius: int = 3) -> np.ndarray:
    """A copy of the image with each object's keypoints [N, 9, 2] (pixels): the ones the solver used
    (confidence > 0) filled, the others hollow; keypoint 8 (the 3D centre) larger."""
    out = np.ascontiguousarray(image_bgr.copy())
    kp = np.asarray(keypoints, dtype=np.float64).reshape(-1, 9, 2)
    conf = np.asarray(confidences, dtype=np.float64).reshape(-1, 9)
    h, w = out.shape[:2]
    for i in range(len(kp)):
        color = tuple(int(c) for c in colors[i])
        for j in range(9):
            u, v = kp[i, j]
            if not (np.isfinite(u) and np.isfinite(v)) or not (-w <= u <= 2 * w and -h <= v <= 2 * h):
                continue
            r = radius + 2 if j == 8 else radius
            cv2.circle(out, (int(round(u)), int(round(v))), r, color, -1 if conf[i, j] > 0 else 1, cv2.LINE_AA)
    return out


def covariance_ellipse(center_xz: np.ndarray, covariance_xz: np.ndarray, sigmas: float = 1.0,
                       points: int = 48) -> np.ndarray:
    """Outline [points, 2] in (x, z) metres of the ``sigmas``-sigma ellipse of a 2x2 covariance."""
    values, vectors = np.linalg.eigh(np.asarray(covariance_xz, dtype=np.float64).reshape(2, 2))
    t = np.linspace(0.0, 2.0 * np.pi, points, endpoint=False)
    circle = np.stack([np.cos(t), np.sin(t)], 1) * (sigmas * np.sqrt(np.maximum(values, 0.0)))
    return np.asarray(center_xz, dtype=np.float64).reshape(1, 2) + circle @ vectors.T


def birds_eye_view(
    boxes_sets: Sequence[Tuple[Boxes3D, Color]],
    x_range: Tuple[float, float] = (-25.0, 25.0),
    z_range: Tuple[float, float] = (0.0, 70.0),
    pixels_per_metre: float = 8.0,
    ellipses: Sequence[Tuple[np.ndarray, Color]] = (),
) -> np.ndarray:
    """A top-down picture (camera at the bottom centre, z up the picture) of several box sets,
    each drawn in its colour with its heading edge thicker, and outlines [k, 2] of (x, z) points
    (``ellipses``: e.g. :func:`covariance_ellipse`); a 10 m grid for scale."""
    w = int((x_range[1] - x_range[0]) * pixels_per_metre)
    h = int((z_range[1] - z_range[0]) * pixels_per_metre)
    img = np.full((h, w, 3), 30, np.uint8)

    def to_px(x, z):
        return np.stack([(x - x_range[0]) * pixels_per_metre, (z_range[1] - z) * pixels_per_metre], -1)

    for metres in range(int(z_range[0]), int(z_range[1]) + 1, 10):
        y = int(to_px(np.array(0.0), np.array(float(metres)))[1])
        cv2.line(img, (0, y), (w - 1, y), (60, 60, 60), 1)
        cv2.putText(img, f"{metres} m", (4, max(12, y - 3)), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (120, 120, 120), 1)
    for metres in range(int(x_range[0]) // 10 * 10, int(x_range[1]) + 1, 10):
        x = int(to_px(np.array(float(metres)), np.array(0.0))[0])
        cv2.line(img, (x, 0), (x, h - 1), (60, 60, 60), 1)
    cam = to_px(np.array(0.0), np.array(z_range[0])).astype(int)
    cv2.circle(img, (int(cam[0]), int(cam[1]) - 3), 4, (255, 255, 255), -1)
    for boxes, color in boxes_sets:
        if len(boxes) == 0:
            continue
        corners = box_keypoints(boxes.location, boxes.dimensions, boxes.rotation_y)[:, :4]  # bottom face
        px = np.ascontiguousarray(np.round(to_px(corners[..., 0], corners[..., 2])), dtype=np.int32)
        for quad in px:
            cv2.polylines(img, [quad.reshape(-1, 1, 2)], True, color, 1, cv2.LINE_AA)
            cv2.line(img, tuple(quad[0]), tuple(quad[1]), color, 3, cv2.LINE_AA)  # front edge
    for outline, color in ellipses:
        px = np.round(to_px(outline[:, 0], outline[:, 1]))
        if np.isfinite(px).all() and np.abs(px).max() < 1e5:
            cv2.polylines(img, [px.astype(np.int32).reshape(-1, 1, 2)], True, color, 1, cv2.LINE_AA)
    return img


def side_by_side(image: np.ndarray, bev: np.ndarray) -> np.ndarray:
    """The camera picture with the bird's-eye view to its right, scaled to the same height."""
    scale = image.shape[0] / bev.shape[0]
    bev_r = cv2.resize(bev, (max(1, int(bev.shape[1] * scale)), image.shape[0]), interpolation=cv2.INTER_AREA)
    return np.concatenate([image, bev_r], axis=1)


WHITE: Color = (255, 255, 255)
ELLIPSE_COLOR: Color = (255, 0, 255)


def truth_boxes(label_path: Union[str, Path]) -> Optional[Boxes3D]:
    """The labelled boxes of a KITTI label file (DontCare dropped) for drawing; None if there is no file."""
    path = Path(label_path)
    if not path.is_file():
        return None
    gt = read_label(path)
    gt = gt[gt.type != "DontCare"]
    return Boxes3D(gt.location, gt.dimensions, gt.rotation_y)


def center_ellipses(detections: Sequence[Detection], sigmas: float = 1.0) -> list:
    """(outline, colour) of the ``sigmas``-sigma (x, z) ellipse of each detection with a covariance."""
    out = []
    for d in detections:
        if d.covariance is not None and np.isfinite(d.covariance).all():
            cov = np.asarray(d.covariance)[np.ix_([0, 2], [0, 2])]
            out.append((covariance_ellipse(d.center[[0, 2]], cov, sigmas), ELLIPSE_COLOR))
    return out


def render_detections(image_bgr: np.ndarray, P: np.ndarray, detections: Sequence[Detection],
                      truth: Optional[Boxes3D] = None) -> np.ndarray:
    """The picture rtm3d-detect and rtm3d-replay write: detections ("class score", class colours)
    drawn on the image, ground truth in thin white when given, and a bird's-eye view beside it with
    each detection's 1-sigma ellipse of its centre (magenta)."""
    boxes = detections_to_boxes(detections)
    picture, sets = image_bgr, []
    if truth is not None and len(truth):
        picture = draw_boxes(picture, P, truth, colors=[WHITE] * len(truth), thickness=1)
        sets.append((truth, WHITE))
    picture = draw_boxes(picture, P, boxes, labels=[f"{d.class_name} {d.score:.2f}" for d in detections],
                         colors=[class_color(d.class_name) for d in detections])
    sets.append((boxes, (0, 200, 255)))
    return side_by_side(picture, birds_eye_view(sets, ellipses=center_ellipses(detections)))


# ------------------------------------------------------------------------------ tracks
_GOLDEN = 0.6180339887498949


def track_color(track_id: int) -> Color:
    """A stable, saturated colour per track id: hues stepped by the golden ratio, so ids close in
    number (born close in time, often side by side) get far-apart colours."""
    hue = int(round(((int(track_id) * _GOLDEN) % 1.0) * 179))
    bgr = cv2.cvtColor(np.uint8([[[hue, 220, 255]]]), cv2.COLOR_HSV2BGR)[0, 0]
    return int(bgr[0]), int(bgr[1]), int(bgr[2])


def _bev_pixels(x: np.ndarray, z: np.ndarray, x_range: Tuple[float, float], z_range: Tuple[float, float],
                pixels_per_metre: float) -> np.ndarray:
    """(x, z) metres -> [..., 2] pixels of :func:`birds_eye_view`'s picture (same ranges and scale)."""
    return np.stack([(np.asarray(x) - x_range[0]) * pixels_per_metre, (z_range[1] - np.asarray(z)) * pixels_per_metre],
                    -1)


def draw_tracks_bev(boxes: Boxes3D, ids: Sequence[int], trails: Sequence[Optional[np.ndarray]] = (),
                    truth: Optional[Boxes3D] = None, x_range: Tuple[float, float] = (-25.0, 25.0),
                    z_range: Tuple[float, float] = (0.0, 70.0), pixels_per_metre: float = 8.0) -> np.ndarray:
    """:func:`birds_eye_view` of tracked boxes: each in its id's colour (:func:`track_color`) with the id
    written beside it, its trail -- points [K, 3] (x, y, z) or [K, 2] (x, z) in the same camera frame,
    oldest first -- as a line fading into the past; ground truth, when given, in thin white below."""
    img = birds_eye_view([(truth, WHITE)] if truth is not None and len(truth) else [], x_range, z_range,
                         pixels_per_metre)
    h, w = img.shape[:2]
    for trail, track_id in zip(trails, ids):
        if trail is None or len(trail) < 2:
            continue
        xz = np.asarray(trail, dtype=np.float64)[:, [0, -1]]
        px = _bev_pixels(xz[:, 0], xz[:, 1], x_range, z_range, pixels_per_metre)
        if not np.isfinite(px).all() or np.abs(px).max() > 1e5:
            continue
        px = np.round(px).astype(np.int32)
        color = np.array(track_color(track_id), dtype=np.float64)
        for k in range(1, len(px)):  # older segments darker: the direction of travel reads at a glance
            shade = tuple(int(c) for c in color * (0.25 + 0.75 * k / (len(px) - 1)))
            cv2.line(img, tuple(px[k - 1]), tuple(px[k]), shade, 2, cv2.LINE_AA)
    if len(boxes) == 0:
        return img
    corners = box_keypoints(boxes.location, boxes.dimensions, boxes.rotation_y)[:, :4]  # bottom face
    quads = _bev_pixels(corners[..., 0], corners[..., 2], x_range, z_range, pixels_per_metre)
    for quad, track_id in zip(np.ascontiguousarray(np.round(quads), dtype=np.int32), ids):
        color = track_color(track_id)
        cv2.polylines(img, [quad.reshape(-1, 1, 2)], True, color, 2, cv2.LINE_AA)
        cv2.line(img, tuple(quad[0]), tuple(quad[1]), color, 4, cv2.LINE_AA)  # front edge
        x, y = int(quad[:, 0].max()) + 3, int(quad[:, 1].min()) + 4
        if 0 <= x < w and 0 <= y < h:
            cv2.putText(img, str(int(track_id)), (x, max(10, y)), cv2.FONT_HERSHEY_SIMPLEX, 0.45, color, 1,
                        cv2.LINE_AA)
    return img


def render_tracks(image_bgr: np.ndarray, P: np.ndarray, boxes: Boxes3D, ids: Sequence[int],
                  trails: Sequence[Optional[np.ndarray]] = (), truth: Optional[Boxes3D] = None) -> np.ndarray:
    """The picture of one tracked frame: the boxes on the image labelled "#id" in their id's colour (the
    class would crowd the far boxes; the shape tells it), and beside it :func:`draw_tracks_bev` with
    their trails (``boxes`` and ``trails`` in the frame ``P`` projects from)."""
    picture = draw_boxes(image_bgr, P, boxes, labels=[f"#{int(i)}" for i in ids], colors=[track_color(i) for i in ids])
    return side_by_side(picture, draw_tracks_bev(boxes, ids, trails, truth))
