"""Frames and whole KITTI-layout datasets from the synthetic scenes.

Each frame uses its own ``numpy.random.Generator`` seeded from (seed, frame index), so frame k
is the same whether 10 or 10 000 frames are generated, and a dataset is byte-identical for the
same seed (OpenCV's PNG encoder is deterministic).
"""
from __future__ import annotations

import sys
import time
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Dict, List, NamedTuple, Optional, Sequence, Tuple, Union

import cv2
import numpy as np
from tqdm import tqdm

from rtm3d_core.core.geometry import projected_box2d, rotation_y_to_alpha
from rtm3d_core.core.data_domain import write_synthetic_marker
from rtm3d_core.kitti import KittiCalib, KittiObjects, write_calib, write_label, write_split
from .camera import KITTI_IMAGE_SIZE, SyntheticCamera
from .render import RenderedView, prepare_scene, render_view
from .scene import SceneObject, sample_scene

#: Objects with fewer visible pixels than this are not labelled (not really in the picture).
MIN_VISIBLE_PIXELS = 12
#: Visible share of an object's own pixels above which it is occlusion level 0, resp. 1; below
#: the second it is level 2 (KITTI's 3, "unknown", is never produced: we always know).
OCCLUSION_THRESHOLDS = (0.8, 0.4)
_SPLIT_STREAM = 2**32 - 1  # frame indices never reach this, so the split draws its own stream


class Frame(NamedTuple):
    """One rendered frame; unpacks as (image_left, image_right, objects, calib)."""

    image_left: np.ndarray  # BGR uint8, seen through P2 (image_2)
    image_right: np.ndarray  # BGR uint8, seen through P3 (image_3)
    objects: KittiObjects  # labels of image_2
    calib: KittiCalib


@dataclass(frozen=True)
class DatasetSummary:
    out_dir: Path
    frames: int
    train_ids: List[str]
    val_ids: List[str]
    objects_per_class: Dict[str, int] = field(default_factory=dict)
    seconds: float = 0.0

    @property
    def frames_per_second(self) -> float:
        return self.frames / self.seconds if self.seconds > 0 else float("inf")


def frame_rng(seed: int, index: int) -> np.random.Generator:
    """The generator of frame ``index``: independent of how many frames are made."""
    return np.random.default_rng(np.random.SeedSequence([int(seed), int(index)]))


def occlusion_level(visible_share: np.ndarray) -> np.ndarray:
    share = np.asarray(visible_share, dtype=np.float64)
    fully, partly = OCCLUSION_THRESHOLDS
    return np.where(share > fully, 0, np.where(share > partly, 1, 2)).astype(np.int64)


def truncation(P: np.ndarray, location: np.ndarray, dimensions: np.ndarray, rotation_y: np.ndarray,
               image_size: Tuple[int, int]) -> np.ndarray:
    """Share of each projected (near-plane cut, unclipped) 2D box's area lying outside the image."""
    full = projected_box2d(P, location, dimensions, rotation_y)
    inside = projected_box2d(P, location, dimensions, rotation_y, image_size)
    area_full = (full[:, 2] - full[:, 0]) * (full[:, 3] - full[:, 1])
    area_in = np.clip(inside[:, 2] - inside[:, 0], 0, None) * np.clip(inside[:, 3] - inside[:, 1], 0, None)
    with np.errstate(divide="ignore", invalid="ignore"):
        share = np.where(area_full > 0, 1.0 - area_in / area_full, 1.0)
    return np.clip(share, 0.0, 1.0)


def label_objects(objects: Sequence[SceneObject], view: RenderedView, P: np.ndarray,
                  image_size: Tuple[int, int]) -> KittiObjects:
    """KITTI labels of what ``view`` shows: objects with under MIN_VISIBLE_PIXELS visible pixels or
    a centre behind the camera are left out; all others keep their class (no DontCare)."""
    if not objects:
        return KittiObjects.empty()
    kitti, keep = label_all_objects(objects, view, P, image_size)
    return kitti[keep]


def label_all_objects(objects: Sequence[SceneObject], view: RenderedView, P: np.ndarray,
                      image_size: Tuple[int, int]) -> Tuple[KittiObjects, np.ndarray]:
    """The labels of every object (in order) and the mask of those :func:`label_objects` keeps."""
    if not objects:
        return KittiObjects.empty(), np.zeros(0, dtype=bool)
    loc = np.array([o.location for o in objects], dtype=np.float64)
    dims = np.array([o.dimensions for o in objects], dtype=np.float64)
    ry = np.array([o.rotation_y for o in objects], dtype=np.float64)
    center = loc.copy()
    center[:, 1] -= dims[:, 0] / 2
    center_depth = center @ np.asarray(P)[2, :3] + np.asarray(P)[2, 3]
    assert view.visible is not None and view.alone is not None, "render with with_ids=True"
    keep = (view.visible >= MIN_VISIBLE_PIXELS) & (center_depth > 0)
    share = view.visible / np.maximum(view.alone, 1)
    kitti = KittiObjects(
        type=np.array([o.type for o in objects], dtype=str),
        truncated=truncation(P, loc, dims, ry, image_size),
        occluded=occlusion_level(share),
        alpha=rotation_y_to_alpha(ry, loc),
        bbox=projected_box2d(P, loc, dims, ry, image_size),
        dimensions=dims, location=loc, rotation_y=ry,
    )
    return kitti, keep


def _camera_for(image_size: Optional[Tuple[int, int]], camera: Optional[SyntheticCamera]) -> SyntheticCamera:
    """``camera``, or KITTI's scaled to ``image_size``; both given must agree on the size."""
    if camera is None:
        return SyntheticCamera.kitti(KITTI_IMAGE_SIZE if image_size is None else image_size)
    if image_size is not None and tuple(image_size) != camera.image_size:
        raise ValueError(f"image_size {tuple(image_size)} differs from the camera's {camera.image_size}")
    return camera


def render_frame(rng: np.random.Generator, image_size: Optional[Tuple[int, int]] = None,
                 objects: Optional[Sequence[SceneObject]] = None,
                 calib: Optional[KittiCalib] = None, camera: Optional[SyntheticCamera] = None) -> Frame:
    """Render one stereo frame through ``camera`` (default: KITTI's, scaled to ``image_size``,
    default KITTI's size). With ``objects`` those boxes are placed (on a random backdrop) instead of
    sampled ones; their y is used as given, so put them on y ~ the camera height to stand on the
    ground. ``calib`` replaces the camera's P0..P3. Labels are for the left image (P2)."""
    camera = _camera_for(image_size, camera)
    image_size = camera.image_size
    calib = camera.calib() if calib is None else calib
    scene = sample_scene(rng, calib.P2, image_size, objects, camera.height_above_ground, camera.pitch_deg)
    prepared = prepare_scene(scene)
    left = render_view(scene, calib.P2, image_size, rng, with_ids=True, prepared=prepared)
    right = render_view(scene, calib.P3, image_size, rng, prepared=prepared)
    return Frame(left.image, right.image, label_objects(scene.objects, left, calib.P2, image_size), calib)


def split_ids(frames: int, seed: int, val_fraction: float) -> Tuple[List[str], List[str]]:
    """(train ids, val ids), each sorted; round(val_fraction * frames) frames go to val."""
    if not 0.0 <= val_fraction <= 1.0:
        raise ValueError(f"val_fraction must be in [0, 1], got {val_fraction}")
    n_val = int(round(val_fraction * frames))
    order = np.random.default_rng(np.random.SeedSequence([int(seed), _SPLIT_STREAM])).permutation(frames)
    val = set(order[:n_val].tolist())
    ids = [f"{i:06d}" for i in range(frames)]
    return [ids[i] for i in range(frames) if i not in val], [ids[i] for i in range(frames) if i in val]


def _write_png(path: Path, image: np.ndarray) -> None:
    if not cv2.imwrite(str(path), image):
        raise OSError(f"could not write {path}")


def generate_dataset(out_dir: Union[str, Path], frames: int, seed: int, val_fraction: float = 0.2,
                     image_size: Optional[Tuple[int, int]] = None, progress: bool = False,
                     camera: Optional[SyntheticCamera] = None) -> DatasetSummary:
    """Write ``frames`` frames seen through ``camera`` (default: KITTI's at ``image_size``, default
    KITTI's size) in KITTI's layout under ``out_dir``::

        training/{image_2,image_3,calib,label_2}/000000.{png,txt}   ImageSets/{train,val}.txt

    Existing files of the same names are overwritten; nothing else is removed.
    """
    camera = _camera_for(image_size, camera)
    if frames < 0:
        raise ValueError(f"frames must be >= 0, got {frames}")
    if seed < 0:
        raise ValueError(f"seed must be >= 0, got {seed}")
    train_ids, val_ids = split_ids(frames, seed, val_fraction)
    out = Path(out_dir)
    dirs = {name: out / "training" / name for name in ("image_2", "image_3", "calib", "label_2")}
    for d in list(dirs.values()) + [out / "ImageSets"]:
        d.mkdir(parents=True, exist_ok=True)
    counts: Counter = Counter()
    start = time.perf_counter()
    for index in tqdm(range(frames), desc="rtm3d-synth", unit="frame", file=sys.stderr, disable=not progress):
        frame = render_frame(frame_rng(seed, index), camera=camera)
        name = f"{index:06d}"
        _write_png(dirs["image_2"] / f"{name}.png", frame.image_left)
        _write_png(dirs["image_3"] / f"{name}.png", frame.image_right)
        write_calib(dirs["calib"] / f"{name}.txt", frame.calib)
        write_label(dirs["label_2"] / f"{name}.txt", frame.objects)
        counts.update(frame.objects.type.tolist())
    write_split(out / "ImageSets" / "train.txt", train_ids)
    write_split(out / "ImageSets" / "val.txt", val_ids)
    trainval = sorted(train_ids + val_ids)
    write_split(out / "ImageSets" / "trainval.txt", trainval)
    # So that a model trained on this folder records that it saw synthetic scenes only.
    write_synthetic_marker(out, {"seed": seed, "frames": frames, "val_fraction": val_fraction})
    return DatasetSummary(out, frames, train_ids, val_ids, dict(sorted(counts.items())),
                          time.perf_counter() - start)
