"""The debug picture: the input image with the detections' 3D boxes and "class score" labels.

Drawing costs a few milliseconds per frame, so the node should call :func:`make_debug_image` only
when the debug topic has subscribers; this function does nothing else (no message building), so
skipping it skips all of the cost. The drawing itself is ``rtm3d_core.inference.visualize.draw_boxes`` (the
front face carries a cross, colours per class), so the picture matches the rviz markers.
"""
from __future__ import annotations

from typing import Sequence

import numpy as np

from rtm3d_core.core.detection import Detection, detections_to_boxes
from rtm3d_core.inference.visualize import class_color, draw_boxes, draw_keypoints

from .markers import detection_label

__all__ = ["make_debug_image"]


def make_debug_image(
    image_bgr: np.ndarray, P: np.ndarray, detections: Sequence[Detection], thickness: int = 2,
    keypoints: bool = False,
) -> np.ndarray:
    """A copy of ``image_bgr`` (``H x W x 3`` uint8) with each detection drawn through ``P`` (3x4,
    the delivered image's projection), and with ``keypoints`` the 9 keypoints it was fitted to
    (filled where the solver used them). The input is never modified."""
    image_bgr = np.asarray(image_bgr)
    if image_bgr.ndim != 3 or image_bgr.shape[2] != 3 or image_bgr.dtype != np.uint8:
        raise ValueError(
            f"make_debug_image needs an H x W x 3 uint8 image, got {image_bgr.shape} {image_bgr.dtype}"
        )
    if not detections:
        return image_bgr.copy()
    colors = [class_color(d.class_name) for d in detections]
    picture = draw_boxes(
        image_bgr,
        np.asarray(P, dtype=np.float64),
        detections_to_boxes(detections),
        labels=[detection_label(d) for d in detections],
        colors=colors,
        thickness=thickness,
    )
    if keypoints:
        picture = draw_keypoints(picture, np.stack([d.keypoints for d in detections]),
                                 np.stack([d.keypoint_confidences for d in detections]), colors)
    return picture
