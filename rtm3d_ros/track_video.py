"""Pictures of a tracked drive from its two bags: the camera bag (rtm3d-make-bag of a drive: images,
CameraInfo, ``/odom``) and the replayed one (rtm3d-replay with tracking: ``NS/tracks``).

Per image, :func:`rtm3d_core.inference.visualize.render_tracks`: the tracked boxes on the image labelled
"#id" in their id's colour, and a bird's-eye view beside it with each track's trail over the last
``trail_s`` seconds (ground truth in white when a label folder is given). A PNG per frame, and the
frames as an mp4 video (OpenCV's 'mp4v' writer at the bag's frame rate); where OpenCV cannot write one
the PNGs are all there is and the summary says so.

Frames: the tracks arrays are in the image's optical frame (their header's); drawing uses the CameraInfo's
P, which projects from the frame the KITTI labels are in (P2: camera 0, 6 cm beside), so boxes are moved
there by msg_adapters.optical_frame_offset. Trails are kept in the odometry's fixed frame (the bag's
``/odom``: the optical frame's pose) and drawn in the current camera frame: a parked car's trail stays a
dot while the ego drives, a moving car's is its path over the ground. Without odometry they are each
past frame's camera positions (motion relative to the ego).
"""
from __future__ import annotations

import math
import sys
from collections import deque
from dataclasses import dataclass
from pathlib import Path
from typing import Deque, Dict, List, Optional, Tuple, Union

import cv2
import numpy as np

from rtm3d_core.core.geometry import Boxes3D

from .bags import (KITTI_IDS_KEY, BagError, bag_custom_data, deserialize, list_topics, open_bag, read_messages,
                   stamp_to_ns, topics_of_type)

__all__ = ["TrackVideoSummary", "track_boxes", "write_track_video"]

ODOMETRY_TYPE = "nav_msgs/msg/Odometry"
TRACKS_TYPE = "vision_msgs/msg/Detection3DArray"


@dataclass
class TrackVideoSummary:
    frames: int
    png_dir: Path
    video: Optional[Path]  # None: OpenCV could not write the video
    fps: float
    with_odometry: bool
    warning: str = ""


def track_boxes(array, offset: np.ndarray) -> Tuple[Boxes3D, List[int], List[str]]:
    """(boxes, ids, class names) of a tracks Detection3DArray, the boxes moved by ``-offset`` (from the
    image's optical frame to the one P projects from; msg_adapters' conventions undone: centre -> bottom
    face, size (l, h, w) -> (h, w, l), the quaternion about y -> rotation_y)."""
    n = len(array.detections)
    if n == 0:
        return Boxes3D.empty(), [], []
    location, dims, ry = np.zeros((n, 3)), np.zeros((n, 3)), np.zeros(n)
    for i, d in enumerate(array.detections):
        c, s, q = d.bbox.center.position, d.bbox.size, d.bbox.center.orientation
        location[i] = (c.x, c.y + s.y / 2.0, c.z)
        dims[i] = (s.y, s.z, s.x)
        ry[i] = 2.0 * math.atan2(q.y, q.w)
    names = [d.results[0].hypothesis.class_id if d.results else "" for d in array.detections]
    return Boxes3D(location - np.asarray(offset), dims, ry), [int(d.id) for d in array.detections], names


class _Trails:
    """Each track's recent positions in a fixed frame (the odometry's, else none), handed back in the
    current camera frame."""

    def __init__(self, trail_s: float) -> None:
        self.trail_s = trail_s
        self.points: Dict[int, Deque[Tuple[float, np.ndarray]]] = {}

    def update(self, stamp_s: float, pose: Optional[np.ndarray], ids: List[int], optical: np.ndarray,
               offset: np.ndarray) -> List[np.ndarray]:
        """Add this frame's positions (optical frame); the trails [K, 3] of ``ids`` in P's frame."""
        for track_id, point in zip(ids, optical):
            fixed = point if pose is None else pose[:3, :3] @ point + pose[:3, 3]
            self.points.setdefault(track_id, deque()).append((stamp_s, fixed))
        for track_id in list(self.points):
            trail = self.points[track_id]
            while trail and trail[0][0] < stamp_s - self.trail_s:
                trail.popleft()
            if not trail:
                del self.points[track_id]
        out = []
        for track_id in ids:
            fixed = np.array([p for _, p in self.points[track_id]])
            here = fixed if pose is None else (fixed - pose[:3, 3]) @ pose[:3, :3]  # R^T (p - t), as rows
            out.append(here - np.asarray(offset))
        return out


class _Video:
    """An mp4 opened at the first frame's size; frames of another size are resized to it."""

    def __init__(self, path: Path, fps: float) -> None:
        self.path, self.fps = path, fps
        self.writer: Optional[cv2.VideoWriter] = None
        self.size: Optional[Tuple[int, int]] = None
        self.failed = False

    def write(self, frame: np.ndarray) -> None:
        if self.failed:
            return
        if self.writer is None:
            # Even sizes: some players (and H.264 fallbacks) refuse odd ones.
            self.size = (frame.shape[1] // 2 * 2, frame.shape[0] // 2 * 2)
            self.writer = cv2.VideoWriter(str(self.path), cv2.VideoWriter_fourcc(*"mp4v"), self.fps, self.size)
            if not self.writer.isOpened():
                self.failed, self.writer = True, None
                return
        if (frame.shape[1], frame.shape[0]) != self.size:
            frame = cv2.resize(frame, self.size, interpolation=cv2.INTER_AREA)
        self.writer.write(frame)

    def close(self) -> None:
        if self.writer is not None:
            self.writer.release()


def _only_topic(bag: Path, topics, msgtype: str, suffix: str = "") -> Optional[str]:
    candidates = [t.name for t in topics_of_type(topics, [msgtype]) if t.name.endswith(suffix)]
    if len(candidates) > 1:
        raise BagError(bag, f"several {msgtype} topics ({', '.join(candidates)}); cannot tell which to draw")
    return candidates[0] if candidates else None


def _tracks_by_stamp(bag: Path) -> Dict[int, object]:
    """The replayed bag's tracks arrays by header stamp (ns)."""
    topic = _only_topic(bag, list_topics(bag), TRACKS_TYPE, "/tracks")
    if topic is None:
        raise BagError(bag, "no tracks topic (NS/tracks, vision_msgs/msg/Detection3DArray): replay with tracking on")
    with open_bag(bag) as reader:
        arrays = [deserialize(m.data, m.msgtype) for m in read_messages(reader, [topic])]
    return {stamp_to_ns(a.header.stamp): a for a in arrays}


def _frame_rate(stamps_ns: List[int]) -> float:
    steps = np.diff(np.asarray(stamps_ns, dtype=np.float64))
    steps = steps[steps > 0]
    return float(1e9 / np.median(steps)) if len(steps) else 10.0


def write_track_video(camera_bag: Union[str, Path], tracks_bag: Union[str, Path], png_dir: Union[str, Path],
                      video: Union[str, Path], labels_dir: Optional[Union[str, Path]] = None,
                      trail_s: float = 2.0) -> TrackVideoSummary:
    """Draw every image of ``camera_bag`` with its tracks (see the module docstring); BagError for bags
    that do not fit together (no tracks topic)."""
    camera_bag, tracks_bag, png_dir, video = Path(camera_bag), Path(tracks_bag), Path(png_dir), Path(video)
    png_dir.mkdir(parents=True, exist_ok=True)
    tracks = _tracks_by_stamp(tracks_bag)
    topics = list_topics(camera_bag)
    odom_topic = _only_topic(camera_bag, topics, ODOMETRY_TYPE)
    image_topic = _only_topic(camera_bag, topics, "sensor_msgs/msg/Image")
    info_topic = _only_topic(camera_bag, topics, "sensor_msgs/msg/CameraInfo")
    if image_topic is None or info_topic is None:
        raise BagError(camera_bag, "needs one sensor_msgs/msg/Image and one CameraInfo topic")
    ids = bag_custom_data(camera_bag).get(KITTI_IDS_KEY, "").split()
    sink = _Video(video, _frame_rate(sorted(tracks)))
    state = _DrawState(_Trails(trail_s), Path(labels_dir) if labels_dir is not None else None, ids)
    try:
        with open_bag(camera_bag) as reader:
            wanted = [t for t in (image_topic, info_topic, odom_topic) if t]
            for msg in read_messages(reader, wanted):
                picture = state.message(msg, image_topic, tracks)
                if picture is not None:
                    cv2.imwrite(str(png_dir / f"{state.frames - 1:06d}.png"), picture)
                    sink.write(picture)
    finally:
        sink.close()
    warning = "" if not sink.failed else f"OpenCV could not open an mp4 writer for {video}: PNGs only"
    if warning:
        print(f"rtm3d-demo: warning: {warning}", file=sys.stderr)
    return TrackVideoSummary(state.frames, png_dir, None if sink.failed else video, sink.fps,
                             odom_topic is not None, warning)


class _DrawState:
    """The camera bag read in order: the latest P and pose, then each image drawn with its tracks."""

    def __init__(self, trails: _Trails, labels_dir: Optional[Path], kitti_ids: List[str]) -> None:
        self.trails, self.labels_dir, self.kitti_ids = trails, labels_dir, kitti_ids
        self.P: Optional[np.ndarray] = None
        self.pose: Optional[np.ndarray] = None
        self.frames = 0

    def message(self, msg, image_topic: str, tracks: Dict[int, object]) -> Optional[np.ndarray]:
        from msg_adapters import camera_info_to_projection, image_to_bgr, odometry_to_pose, optical_frame_offset
        from rtm3d_core.inference.visualize import render_tracks, truth_boxes

        value = deserialize(msg.data, msg.msgtype)
        if msg.msgtype == ODOMETRY_TYPE:
            self.pose = odometry_to_pose(value).world_from_child
            return None
        if msg.topic != image_topic:
            self.P = camera_info_to_projection(value)
            return None
        if self.P is None:
            return None
        index, self.frames = self.frames, self.frames + 1
        stamp = stamp_to_ns(value.header.stamp)
        offset = optical_frame_offset(self.P)
        array = tracks.get(stamp)
        boxes, ids, _ = track_boxes(array, offset) if array is not None else (Boxes3D.empty(), [], [])
        optical = boxes.location + offset if len(boxes) else np.zeros((0, 3))
        trails = self.trails.update(stamp * 1e-9, self.pose, ids, optical, offset)
        truth = None
        if self.labels_dir is not None:
            name = self.kitti_ids[index] if index < len(self.kitti_ids) else f"{index:06d}"
            truth = truth_boxes(self.labels_dir / f"{name}.txt")
        return render_tracks(image_to_bgr(value), self.P, boxes, ids, trails, truth)
