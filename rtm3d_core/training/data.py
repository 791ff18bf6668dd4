"""KITTI object data straight from the benchmark's own layout - no conversion step.

    ROOT/training/image_2/000123.png   (and image_3/ for the paper's right-image augmentation)
    ROOT/training/calib/000123.txt
    ROOT/training/label_2/000123.txt
    ROOT/ImageSets/train.txt, val.txt  (frame ids, one a line)

The official code converts KITTI to COCO json first; that detour is users' most common stumbling
block, so we read the files directly. A sample is the network input (augmented for training, then
fitted into the input size exactly as the Detector does at inference) with its training targets.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Dict, List, Optional, Sequence, Tuple, Union

import cv2
import numpy as np
import torch
from torch.utils.data import Dataset

from rtm3d_core.training.augment import random_augment
from rtm3d_core.core.config import RTM3DConfig
from rtm3d_core.core.encoding import DimensionStats, normalize_image
from rtm3d_core.kitti import KittiFileNotFoundError, KittiObjects, read_calib, read_label, read_split
from rtm3d_core.core.preprocess import apply_transform, fit_to_input, fit_transform, native_transform, pad_colour
from rtm3d_core.training.targets import ObjectLabels, box_area_range, build_targets, collate_targets

PathLike = Union[str, Path]


def resolve_split(root: PathLike, split: Optional[str]) -> List[str]:
    """Frame ids of a split given by name (ROOT/ImageSets/NAME.txt) or path; None = every label."""
    root = Path(root)
    if split is None:
        label_dir = root / "training" / "label_2"
        if not label_dir.is_dir():
            raise KittiFileNotFoundError(label_dir, "no label_2 folder")
        return sorted(p.stem for p in label_dir.glob("*.txt"))
    path = Path(split)
    if not path.is_file():
        path = root / "ImageSets" / f"{split}.txt"
    return read_split(path)


def labels_to_objects(objects: KittiObjects, class_names: Sequence[str]) -> ObjectLabels:
    """The trainable objects of a label file: classes in ``class_names`` (DontCare, Van, Misc,
    ... are not trained on), with their labelled 2D boxes."""
    index = {c: i for i, c in enumerate(class_names)}
    keep = np.array([t in index for t in objects.type], dtype=bool)
    sel = objects[keep]
    return ObjectLabels(
        class_index=np.array([index[t] for t in sel.type], dtype=np.int64),
        dimensions=sel.dimensions, location=sel.location, rotation_y=sel.rotation_y, box2d=sel.bbox,
    )


def _transform_boxes(box2d: Optional[np.ndarray], A: np.ndarray, size: Tuple[int, int]) -> Optional[np.ndarray]:
    if box2d is None:
        return None
    pts = np.stack([box2d[:, [0, 1]], box2d[:, [2, 3]]], 1)  # [N, 2, 2]
    out = (pts * A[[0, 1], [0, 1]] + A[:2, 2]).reshape(-1, 4)
    out[:, [0, 2]] = np.clip(out[:, [0, 2]], 0, size[0] - 1)
    out[:, [1, 3]] = np.clip(out[:, [1, 3]], 0, size[1] - 1)
    return out


@dataclass
class FrameMeta:
    """What validation needs to turn a sample's outputs back into boxes of the original frame."""

    frame_id: str
    P: np.ndarray  # P2 of the original image
    image_size: Tuple[int, int]  # (w, h) of the original image


class KittiDataset(Dataset):
    """Samples (image [3, H, W] float32, targets dict, FrameMeta) of one split."""

    def __init__(self, root: PathLike, split: Optional[str], config: RTM3DConfig,
                 dim_stats: Optional[DimensionStats] = None, train: bool = False, seed: int = 0) -> None:
        self.root = Path(root)
        self.frames = resolve_split(self.root, split)
        if not self.frames:
            raise KittiFileNotFoundError(self.root / "ImageSets" / f"{split}.txt", "split lists no frames")
        self.config = config
        self.class_names = tuple(config.model.class_names)
        self.input_size = tuple(config.model.input_size)
        self.train = train
        # The authors' networks (input_convention km3d) are evaluated (calibrate, benchmarks) as they
        # were trained: their centred fit and channel order. Training them is not supported here.
        self.convention = config.model.input_convention
        if train and self.convention != "rtm3d":
            raise ValueError(f"training a model of input convention {self.convention!r} (the authors' KM3D "
                             f"release) is not supported: only evaluation and calibration")
        self.seed = seed
        self.epoch = 0
        self.dim_stats = dim_stats or DimensionStats.defaults(self.class_names)
        self._has_right = (self.root / "training" / "image_3").is_dir()
        # cache_images(): folder -> (uint8 [N, H, W, 3] images shrunk to the input scale, their
        # sizes [N, 2] (w, h), the original sizes [N, 2]); rows of absent images stay empty.
        self._cache: Dict[str, Tuple[np.ndarray, np.ndarray, np.ndarray]] = {}

    def __len__(self) -> int:
        return len(self.frames)

    def set_epoch(self, epoch: int) -> None:
        """Different augmentation each epoch, yet reproducible for a given seed."""
        self.epoch = epoch

    def _path(self, folder: str, frame: str, ext: str) -> Path:
        return self.root / "training" / folder / f"{frame}.{ext}"

    def labels(self, index: int) -> KittiObjects:
        return read_label(self._path("label_2", self.frames[index], "txt"))

    def left_image(self, index: int) -> np.ndarray:
        """Frame ``index``'s left image (BGR uint8) as stored, not augmented."""
        return self._image("image_2", self.frames[index])

    def image_size(self, index: int) -> Tuple[int, int]:
        """(width, height) of frame ``index``'s left image as stored (read from the file)."""
        image = self._image("image_2", self.frames[index])
        return image.shape[1], image.shape[0]

    def _image(self, folder: str, frame: str) -> np.ndarray:
        path = self._path(folder, frame, "png")
        image = cv2.imread(str(path), cv2.IMREAD_COLOR)
        if image is None:
            raise KittiFileNotFoundError(path, "missing or unreadable image")
        return image

    def cache_images(self, progress: bool = False) -> int:
        """Decode every image once and keep it in memory, already shrunk to the network input's
        scale (the first step of fit_to_input), so a training step does not wait for PNG decoding
        and resizing. Shared with DataLoader workers (fork, copy-on-write). Returns the bytes held.

        Equivalent to reading the files: a sample is drawn from the shrunk image with P and the 2D
        boxes mapped by the same transform, so fit_to_input has nothing left to scale.
        """
        from tqdm import tqdm

        folders = ["image_2"] + (["image_3"] if self.train and self._has_right and self.config.train.right_image
                                 else [])
        W, H = self.input_size
        total = 0
        for folder in folders:
            images = np.zeros((len(self.frames), H, W, 3), np.uint8)
            sizes = np.zeros((len(self.frames), 2), np.int64)
            original = np.zeros((len(self.frames), 2), np.int64)
            for i, frame in enumerate(tqdm(self.frames, desc=f"cache {folder}", disable=not progress, leave=False)):
                if folder != "image_2" and not self._path(folder, frame, "png").is_file():
                    continue
                image = self._image(folder, frame)
                fitted, t = fit_to_input(image, self.input_size)
                w, h = min(W, round(image.shape[1] * t.scale)), min(H, round(image.shape[0] * t.scale))
                images[i, :h, :w] = fitted[:h, :w]
                sizes[i] = (w, h)
                original[i] = (image.shape[1], image.shape[0])
            self._cache[folder] = (images, sizes, original)
            total += images.nbytes
        return total

    def _load(self, folder: str, index: int) -> Tuple[np.ndarray, np.ndarray]:
        """(image, A): the image of ``folder`` and the pixel transform A from the file's pixels to
        the returned image's (identity without a cache)."""
        if folder in self._cache:
            images, sizes, original = self._cache[folder]
            w, h = sizes[index]
            if w > 0:
                A = fit_transform(tuple(original[index]), self.input_size).matrix()
                return images[index, :h, :w], A
        return self._image(folder, self.frames[index]), np.eye(3)

    def __getitem__(self, index: int):
        frame = self.frames[index]
        image, A0 = self._load("image_2", index)
        calib = read_calib(self._path("calib", frame, "txt"))
        objects = labels_to_objects(self.labels(index), self.class_names)
        if "image_2" in self._cache:
            meta = FrameMeta(frame, calib.P2.copy(), tuple(int(v) for v in self._cache["image_2"][2][index]))
        else:
            meta = FrameMeta(frame, calib.P2.copy(), (image.shape[1], image.shape[0]))
        P = A0 @ calib.P2
        objects = ObjectLabels(objects.class_index, objects.dimensions, objects.location, objects.rotation_y,
                               _transform_boxes(objects.box2d, A0, (image.shape[1], image.shape[0])))
        if self.train:
            rng = np.random.default_rng([self.seed, self.epoch, index])
            right = None
            if self._has_right and self.config.train.right_image and (
                    "image_3" in self._cache or self._path("image_3", frame, "png").is_file()):
                right_image, A1 = self._load("image_3", index)
                right = (right_image, A1 @ calib.P3)
            image, objects, P = random_augment(image, objects, P, self.config.train, rng, right,
                                               pad_colour(self.convention))
        if self.convention == "rtm3d":
            fitted, transform = fit_to_input(image, self.input_size)
        else:
            transform = native_transform((image.shape[1], image.shape[0]), self.input_size, self.convention)
            fitted = apply_transform(image, transform, pad_colour(self.convention))
        A = transform.matrix()
        objects = ObjectLabels(objects.class_index, objects.dimensions, objects.location, objects.rotation_y,
                               _transform_boxes(objects.box2d, A, self.input_size))
        targets = build_targets(objects, A @ P, self.input_size, self.dim_stats, self.config.target,
                                len(self.class_names))
        # ours: RGB; the authors': cv2's BGR normalised with the same (RGB-ordered) constants
        x = torch.from_numpy(normalize_image(fitted[..., ::-1] if self.convention == "rtm3d" else fitted))
        return x, targets, meta

    def statistics(self) -> Tuple[DimensionStats, Tuple[float, float]]:
        """(per-class dimension statistics, (A_min, A_max) of 2D boxes) over this split's labels:
        the paper's D-bar / D-sigma and the areas its sigma rule is defined by."""
        classes, dims, boxes = [], [], []
        for i in range(len(self)):
            objs = labels_to_objects(self.labels(i), self.class_names)
            classes.append(objs.class_index)
            dims.append(objs.dimensions)
            boxes.append(objs.box2d)
        idx = np.concatenate(classes) if classes else np.zeros(0, np.int64)
        stats = DimensionStats.from_labels(self.class_names, idx, np.concatenate(dims) if dims else np.zeros((0, 3)))
        try:
            area = box_area_range(boxes)
        except ValueError:
            area = (self.config.target.area_min, self.config.target.area_max)
        return stats, area


def collate(batch) -> Tuple[torch.Tensor, Dict[str, torch.Tensor], List[FrameMeta]]:
    images = torch.stack([b[0] for b in batch])
    return images, collate_targets([b[1] for b in batch]), [b[2] for b in batch]
