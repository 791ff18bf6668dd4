"""Coherent synthetic drives written in KITTI's tracking layout (``rtm3d-synth OUT --sequences S
--sequence-frames N [--fps 10]``), plus the same frames as a KITTI object root.

Layout under OUT (SSSS: sequence, 4 digits; NNNNNN: frame within it, 6 digits)::

    training/image_02/SSSS/NNNNNN.png   left colour camera (P2)
    training/image_03/SSSS/NNNNNN.png   right colour camera (P3, KITTI's 0.53 m baseline)
    training/label_02/SSSS.txt          tracking labels of image_02, 17 columns (rtm3d_core.kitti.tracking)
    training/calib/SSSS.txt             tracking calib: P0..P3, R_rect, Tr_velo_cam, Tr_imu_velo
    training/poses/SSSS.txt             the camera's pose per frame (below)
    object/training/{image_2,image_3,calib,label_2}/XXXXXX.{png,txt}   the same frames, KITTI object layout
    object/ImageSets/{train,val,trainval}.txt
    object/frame_map.txt                "XXXXXX SSSS NNNNNN" per line: object frame -> sequence frame
    rtm3d_synth.json, object/rtm3d_synth.json   the synthetic-data marker

calib: the camera's rig (SyntheticCamera.calib: P0..P3 with KITTI's camera offsets, KITTI's R0_rect,
Tr_velo_to_cam and Tr_imu_to_velo), the same values as the object layout's calib files, written once
per sequence with the tracking files' key names (R_rect, Tr_velo_cam, Tr_imu_velo, no colon).

poses: line k holds the 12 numbers (row-major, ``%.9e``) of the 3x4 transform world_from_camera of
frame k, like KITTI odometry's poses files. camera = frame k's rectified camera-0 frame, the frame the
labels' locations are in (x right, y down, z forward; P2 adds image_2's few-centimetre offset);
world = that frame at frame 0, so line 0 is [I | 0]. A point X of frame k's labels is at
``pose_k @ [X, 1]`` in the world: a parked car's location stays put there. The ego has no oxts file.

labels: per frame as in the object layout (rtm3d_core.synth.dataset.label_objects: 2D box, occlusion
from the visible pixels, objects under 12 visible pixels or behind the camera left out), sorted by
track id, with ``truncated`` as tracking's integer level (kitti.tracking.truncation_level); visible
objects farther than LABEL_DEPTH are DontCare rows (track id -1), as KITTI marks far objects. Track
ids are stable per road user within a sequence (drive.World). label_2 of the object layout holds the
same rows in the same order, with the truncated share instead of the level.

object layout: frames numbered in sequence order, 000000 = frame 0 of sequence 0000; images are hard
links to the tracking images (copies where the file system has no hard links). Splits go by sequence
(round(val_fraction * S) whole sequences in val), so neighbouring frames never straddle train and val.

Determinism: sequence q depends only on (seed, q), fps and the camera: its world (drive.World.create:
road, path, facades, densities, ego, road users), texture and per-frame sensor noise each draw from
their own SeedSequence stream, in order along the road or in time, so the same seed gives byte-identical
files and a drive of N frames is the first N frames of a longer one. The ``--frames`` mode is untouched.
"""
from __future__ import annotations

import os
import shutil
import sys
import time
from collections import Counter
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Dict, Iterator, List, NamedTuple, Optional, Sequence, Tuple, Union

import numpy as np
from tqdm import tqdm

from rtm3d_core.core.data_domain import write_synthetic_marker
from rtm3d_core.kitti import (KittiCalib, KittiObjects, KittiTracks, truncation_level, write_calib, write_label,
                              write_split, write_tracking_calib, write_tracking_label)
from .camera import SyntheticCamera
from .dataset import _write_png, label_all_objects, split_ids
from .drive import World
from .render import RenderedView, prepare_scene, render_view
from .scene import SceneObject

#: Visible objects farther than this (camera depth, metres) are written as DontCare.
LABEL_DEPTH = 80.0
DEFAULT_FPS = 10.0
_SEQUENCE_STREAM = 2**32 - 2  # keeps the drives' streams apart from frame_rng's and the split's
_WORLD, _TEXTURE_LEFT, _TEXTURE_RIGHT, _NOISE_LEFT, _NOISE_RIGHT = range(5)


def sequence_seeds(seed: int, sequence: int, stream: int, *more: int) -> np.random.SeedSequence:
    """The seed of one stream of sequence ``sequence``."""
    return np.random.SeedSequence([int(seed), _SEQUENCE_STREAM, int(sequence), int(stream), *[int(m) for m in more]])


def sequence_rng(seed: int, sequence: int, stream: int, *more: int) -> np.random.Generator:
    return np.random.default_rng(sequence_seeds(seed, sequence, stream, *more))


class DriveFrame(NamedTuple):
    """One rendered frame of a drive."""

    image_left: np.ndarray  # BGR uint8, image_02 (P2)
    image_right: np.ndarray  # BGR uint8, image_03 (P3)
    tracks: KittiTracks  # tracking rows of this frame (truncated as the integer level)
    objects: KittiObjects  # the same rows as object labels (truncated as the share)
    pose: np.ndarray  # 3x4 world_from_camera
    calib: KittiCalib


@dataclass(frozen=True)
class SequenceSummary:
    out_dir: Path
    sequences: int
    frames_per_sequence: int
    train_sequences: List[int]
    val_sequences: List[int]
    objects_per_class: Dict[str, int] = field(default_factory=dict)
    tracks: int = 0
    seconds: float = 0.0

    @property
    def frames(self) -> int:
        return self.sequences * self.frames_per_sequence

    @property
    def frames_per_second(self) -> float:
        return self.frames / self.seconds if self.seconds > 0 else float("inf")


def dont_care(objects: KittiObjects) -> KittiObjects:
    """DontCare rows with the 2D boxes of ``objects`` and KITTI's dummy values elsewhere."""
    n = len(objects)
    return KittiObjects(type=np.full(n, "DontCare"), truncated=np.full(n, -1.0), occluded=np.full(n, -1),
                        alpha=np.full(n, -10.0), bbox=objects.bbox, dimensions=np.full((n, 3), -1.0),
                        location=np.full((n, 3), -1000.0), rotation_y=np.full(n, -10.0))


def frame_labels(objects: Sequence[SceneObject], track_ids: Sequence[int], view: RenderedView, P: np.ndarray,
                 image_size: Tuple[int, int], frame: int) -> Tuple[KittiTracks, KittiObjects]:
    """(tracking rows, object rows) of one frame: labelled objects by track id, then DontCare."""
    kitti, keep = label_all_objects(objects, view, P, image_size)
    ids = np.asarray(track_ids, dtype=np.int64)
    near = keep & (kitti.location[:, 2] <= LABEL_DEPTH)
    order = np.flatnonzero(near)[np.argsort(ids[near], kind="stable")]
    labelled, far = kitti[order], dont_care(kitti[keep & ~near])
    rows = KittiObjects.cat([labelled, far])
    levels = np.concatenate([truncation_level(labelled.truncated), np.full(len(far), -1)])
    tracks = KittiTracks(np.full(len(rows), frame), np.concatenate([ids[order], np.full(len(far), -1)]),
                         replace(rows, truncated=levels))
    return tracks, rows


def _relative(start: np.ndarray, pose: np.ndarray) -> np.ndarray:
    """start^-1 @ pose for rigid 4x4 transforms, as 3x4."""
    rotation, translation = start[:3, :3], start[:3, 3]
    out = np.empty((3, 4))
    out[:, :3] = rotation.T @ pose[:3, :3]
    out[:, 3] = rotation.T @ (pose[:3, 3] - translation)
    return out


def drive_world(seed: int, sequence: int, frames: int, fps: float, camera: SyntheticCamera) -> World:
    """The world of drive ``sequence`` at its first frame (what :func:`render_drive` renders)."""
    return World.create(sequence_seeds(seed, sequence, _WORLD), camera, frames / fps)


def render_drive(seed: int, sequence: int, frames: int, fps: float = DEFAULT_FPS,
                 camera: Optional[SyntheticCamera] = None) -> Iterator[DriveFrame]:
    """The frames of drive ``sequence`` through ``camera`` (default: KITTI's), 1 / fps seconds apart."""
    camera = SyntheticCamera.kitti() if camera is None else camera
    calib, size, dt = camera.calib(), camera.image_size, 1.0 / fps
    world = drive_world(seed, sequence, frames, fps, camera)
    start: Optional[np.ndarray] = None
    for k in range(frames):
        if k:
            world.step(dt)
        scene, ids, pose = world.scene()
        ground_from_camera = pose.ground_from_camera()
        if start is None:
            start = ground_from_camera
        prepared = prepare_scene(scene)
        # The texture's brightness pattern stays (same stream every frame), the sensor noise does not.
        left = render_view(scene, calib.P2, size, sequence_rng(seed, sequence, _TEXTURE_LEFT), with_ids=True,
                           prepared=prepared, noise_rng=sequence_rng(seed, sequence, _NOISE_LEFT, k))
        right = render_view(scene, calib.P3, size, sequence_rng(seed, sequence, _TEXTURE_RIGHT), prepared=prepared,
                            noise_rng=sequence_rng(seed, sequence, _NOISE_RIGHT, k))
        tracks, objects = frame_labels(scene.objects, ids, left, calib.P2, size, k)
        relative = np.eye(4)[:3] if k == 0 else _relative(start, ground_from_camera)
        yield DriveFrame(left.image, right.image, tracks, objects, relative, calib)


def _link(source: Path, target: Path) -> None:
    """A hard link ``target`` to ``source`` (replacing an old file), a copy where links fail."""
    if target.exists() or target.is_symlink():
        target.unlink()
    try:
        os.link(source, target)
    except OSError:
        shutil.copyfile(source, target)


def _layout(out: Path) -> Dict[str, Path]:
    dirs = {name: out / "training" / name for name in ("image_02", "image_03", "label_02", "calib", "poses")}
    dirs.update({f"object_{name}": out / "object" / "training" / name for name in ("image_2", "image_3", "calib",
                                                                                  "label_2")})
    dirs["ImageSets"] = out / "object" / "ImageSets"
    for d in dirs.values():
        d.mkdir(parents=True, exist_ok=True)
    return dirs


def _write_sequence(dirs: Dict[str, Path], sequence: int, frames: Iterator[DriveFrame], first: int,
                    bar: tqdm) -> Tuple[List[str], Counter, set]:
    """Write one drive; returns its object-layout ids, its objects per class and its track ids."""
    name = f"{sequence:04d}"
    for key in ("image_02", "image_03"):
        (dirs[key] / name).mkdir(exist_ok=True)
    rows, poses, ids, counts, tracks = [], [], [], Counter(), set()
    calib = None
    for k, frame in enumerate(frames):
        object_id = f"{first + k:06d}"
        for key, object_key, image in (("image_02", "object_image_2", frame.image_left),
                                       ("image_03", "object_image_3", frame.image_right)):
            path = dirs[key] / name / f"{k:06d}.png"
            _write_png(path, image)
            _link(path, dirs[object_key] / f"{object_id}.png")
        write_label(dirs["object_label_2"] / f"{object_id}.txt", frame.objects)
        write_calib(dirs["object_calib"] / f"{object_id}.txt", frame.calib)
        rows.append(frame.tracks)
        poses.append(" ".join(f"{v:.9e}" for v in frame.pose.reshape(-1)))
        ids.append(object_id)
        labelled = frame.tracks.track_id >= 0
        counts.update(frame.tracks.objects.type[labelled].tolist())
        tracks.update(frame.tracks.track_id[labelled].tolist())
        calib = frame.calib
        bar.update(1)
    write_tracking_label(dirs["label_02"] / f"{name}.txt", KittiTracks.cat(rows))
    if calib is not None:
        write_tracking_calib(dirs["calib"] / f"{name}.txt", calib)
    (dirs["poses"] / f"{name}.txt").write_text("".join(line + "\n" for line in poses))
    return ids, counts, tracks


def generate_sequences(out_dir: Union[str, Path], sequences: int, frames: int, seed: int, fps: float = DEFAULT_FPS,
                       val_fraction: float = 0.2, camera: Optional[SyntheticCamera] = None,
                       progress: bool = False) -> SequenceSummary:
    """Write ``sequences`` drives of ``frames`` frames each under ``out_dir`` (layout in the module
    docstring). Existing files of the same names are overwritten; nothing else is removed."""
    if sequences < 1 or frames < 1:
        raise ValueError(f"sequences and frames must be >= 1, got {sequences} and {frames}")
    if seed < 0 or not 0.0 < fps <= 100.0:
        raise ValueError(f"seed must be >= 0 and fps in (0, 100], got {seed} and {fps}")
    camera = SyntheticCamera.kitti() if camera is None else camera
    out = Path(out_dir)
    dirs = _layout(out)
    train, val = ([int(i) for i in ids] for ids in split_ids(sequences, seed, val_fraction))
    split: Dict[int, List[str]] = {}
    counts, tracks, mapping = Counter(), 0, []
    start = time.perf_counter()
    with tqdm(total=sequences * frames, desc="rtm3d-synth", unit="frame", file=sys.stderr,
              disable=not progress) as bar:
        for q in range(sequences):
            ids, seq_counts, seq_tracks = _write_sequence(
                dirs, q, render_drive(seed, q, frames, fps, camera), q * frames, bar)
            split[q] = ids
            counts.update(seq_counts)
            tracks += len(seq_tracks)
            mapping += [f"{object_id} {q:04d} {k:06d}" for k, object_id in enumerate(ids)]
    write_split(dirs["ImageSets"] / "train.txt", [i for q in train for i in split[q]])
    write_split(dirs["ImageSets"] / "val.txt", [i for q in val for i in split[q]])
    write_split(dirs["ImageSets"] / "trainval.txt", [i for q in range(sequences) for i in split[q]])
    (out / "object" / "frame_map.txt").write_text("".join(line + "\n" for line in mapping))
    info = {"seed": seed, "sequences": sequences, "sequence_frames": frames, "fps": fps, "val_fraction": val_fraction}
    write_synthetic_marker(out, info)
    write_synthetic_marker(out / "object", info)
    return SequenceSummary(out, sequences, frames, train, val, dict(sorted(counts.items())), tracks,
                           time.perf_counter() - start)
