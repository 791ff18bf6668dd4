"""Synthetic KITTI-format road scenes: the project's test and demo data (no KITTI download needed).

``generate_dataset`` writes a KITTI-layout folder; ``render_frame`` renders one stereo frame
(optionally with a given list of boxes, see ``make_object``) and returns its labels and calib.
``generate_sequences`` writes coherent drives (drive.py's world model, moving ego and road users) in
KITTI's tracking layout plus an object root of the same frames; ``render_drive`` yields one drive's frames.
"""
from .camera import KITTI_CAMERA_HEIGHT, KITTI_IMAGE_SIZE, CameraError, SyntheticCamera, camera_center, kitti_like_calib
from .dataset import (MIN_VISIBLE_PIXELS, OCCLUSION_THRESHOLDS, DatasetSummary, Frame, frame_rng, generate_dataset,
                      label_objects, occlusion_level, render_frame, split_ids, truncation)
from .render import FACES, PreparedScene, RenderedView, prepare_scene, render_view
from .scene import CLASSES, DIMENSION_STATS, Scene, SceneObject, make_object, sample_scene
from .sequences import DriveFrame, SequenceSummary, generate_sequences, render_drive

__all__ = [
    "CLASSES", "DIMENSION_STATS", "FACES", "KITTI_CAMERA_HEIGHT", "KITTI_IMAGE_SIZE", "CameraError", "SyntheticCamera",
    "MIN_VISIBLE_PIXELS", "OCCLUSION_THRESHOLDS",
    "DatasetSummary", "Frame", "PreparedScene", "RenderedView", "Scene", "SceneObject", "camera_center", "frame_rng",
    "generate_dataset", "kitti_like_calib", "label_objects", "make_object", "occlusion_level", "prepare_scene",
    "render_frame",
    "render_view", "sample_scene", "split_ids", "truncation",
    "DriveFrame", "SequenceSummary", "generate_sequences", "render_drive",
]
