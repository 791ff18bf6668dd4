"""The training camera of a KITTI-layout dataset, measured (rtm3d_core.core.training_camera holds the record).

``rtm3d-train`` records it in the checkpoint it writes; ``rtm3d-checkpoint set-camera`` stamps an existing
checkpoint. Here, not in core, because it reads the split through the training data code.
"""
from __future__ import annotations

import struct
from pathlib import Path
from typing import Optional, Sequence, Tuple

import numpy as np

from rtm3d_core.core.preprocess import fit_transform
from rtm3d_core.core.training_camera import TrainingCamera, TrainingCameraError
from rtm3d_core.kitti import read_calib, read_label
from rtm3d_core.training.data import resolve_split


def _png_size(path: Path) -> Optional[Tuple[int, int]]:
    """(w, h) from a PNG's header without decoding it (None: not a PNG)."""
    with open(path, "rb") as fh:
        head = fh.read(24)
    if len(head) < 24 or head[:8] != b"\x89PNG\r\n\x1a\n" or head[12:16] != b"IHDR":
        return None
    w, h = struct.unpack(">II", head[16:24])
    return int(w), int(h)


def _image_size(path: Path) -> Tuple[int, int]:
    size = _png_size(path) if path.is_file() else None
    if size is not None:
        return size
    import cv2

    image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if image is None:
        raise TrainingCameraError(f"{path}: missing or unreadable image")
    return image.shape[1], image.shape[0]


def measure_training_camera(root: Path, split: Optional[str], input_size: Sequence[int]) -> TrainingCamera:
    """The camera of KITTI-layout data ``root``/``split`` (None: every labelled frame) as the network
    sees it at ``input_size``: median fx, fy and the cx, cy range of each frame's P2 through
    fit_transform, and the median bottom-face y of all labelled objects (DontCare excluded)."""
    root = Path(root)
    size = (int(input_size[0]), int(input_size[1]))
    frames = resolve_split(root, split)
    if not frames:
        raise TrainingCameraError(f"{root}: split {split!r} lists no frames")
    intrinsics, bottoms = [], []
    for frame in frames:
        P2 = read_calib(root / "training" / "calib" / f"{frame}.txt").P2
        P = fit_transform(_image_size(root / "training" / "image_2" / f"{frame}.png"), size).projection_to_input(P2)
        intrinsics.append((P[0, 0], P[1, 1], P[0, 2], P[1, 2]))
        labels = read_label(root / "training" / "label_2" / f"{frame}.txt")
        bottoms.append(labels.location[labels.type != "DontCare", 1])
    k = np.array(intrinsics)
    y = np.concatenate(bottoms) if bottoms else np.zeros(0)
    if not len(y):
        raise TrainingCameraError(f"{root}: no labelled objects to measure the camera height from")
    return TrainingCamera(size, float(np.median(k[:, 0])), float(np.median(k[:, 1])),
                          (float(k[:, 2].min()), float(k[:, 2].max())), (float(k[:, 3].min()), float(k[:, 3].max())),
                          float(np.median(y)), len(frames), f"{root}/{split or 'all'}")
