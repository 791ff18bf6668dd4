"""KITTI tracking benchmark files: ``label_02/SSSS.txt`` (one file per sequence) and ``calib/SSSS.txt``.

A tracking label line has 17 fields (18 with a score, in results)::

    frame track_id type truncated occluded alpha x1 y1 x2 y2 h w l x y z rotation_y [score]

The last 15 are the object benchmark's label_2 fields (:mod:`rtm3d_core.kitti.labels`) with two
differences that KITTI's tracking devkit spells out:

* ``truncated`` is an integer level, not a share: 0 not truncated, 1 partly, 2 largely
  (:func:`truncation_level` maps a share to these with :data:`TRUNCATION_LEVEL_THRESHOLDS`);
* ``DontCare`` rows (regions to ignore) have ``track_id`` -1, truncated and occluded -1, alpha -10,
  dimensions -1 and location -1000 (a real bbox, nothing else).

``occluded`` is 0 fully visible, 1 partly, 2 largely occluded, 3 unknown. Floats are written with
six decimals ("%f"), as KITTI's own files are; the score, if any, as the shortest exact decimal.

Tracking *results* (a tracker's output, what rtm3d-eval-tracking scores) are the same lines with the
score: :func:`write_tracking_results` writes them from Track objects or ``(id, Detection)`` pairs
(truncated and occluded -1), :func:`read_tracking_results` reads them back.

A tracking calib file holds the same matrices as an object one but spells them as KITTI's tracking
files do: ``P0:`` .. ``P3:`` with a colon, then ``R_rect``, ``Tr_velo_cam`` and ``Tr_imu_velo``
without one. :func:`read_tracking_calib` reads both spellings (and the object benchmark's key names).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Dict, Iterable, List, Optional, Protocol, Sequence, Tuple, Union

import numpy as np

from .calib import CALIB_ALIASES, CALIB_SHAPES, OPTIONAL_KEYS, KittiCalib
from .errors import KittiFormatError, PathLike, read_text_file
from .labels import KittiObjects

#: Field names of a tracking label line, in file order.
TRACKING_FIELD_NAMES: Tuple[str, ...] = (
    "frame", "track_id", "type", "truncated", "occluded", "alpha",
    "bbox x1", "bbox y1", "bbox x2", "bbox y2", "height", "width", "length",
    "location x", "location y", "location z", "rotation_y", "score",
)
#: A truncated share (of the 2D box outside the image) below the first value is level 0, below the
#: second level 1, else level 2.
TRUNCATION_LEVEL_THRESHOLDS = (0.05, 0.5)
#: The calib keys in file order with the spelling of KITTI's tracking files (colon or not).
TRACKING_CALIB_KEYS: Tuple[Tuple[str, str], ...] = (
    ("P0", "P0:"), ("P1", "P1:"), ("P2", "P2:"), ("P3", "P3:"),
    ("R0_rect", "R_rect"), ("Tr_velo_to_cam", "Tr_velo_cam"), ("Tr_imu_to_velo", "Tr_imu_velo"),
)
_INT_RANGES = {"frame": (0, None), "track_id": (-1, None), "truncated": (-1, 2), "occluded": (-1, 3)}


def truncation_level(share: Union[float, np.ndarray]) -> np.ndarray:
    """Tracking's integer truncation level (0, 1, 2) of truncated shares in [0, 1]."""
    share = np.asarray(share, dtype=np.float64)
    low, high = TRUNCATION_LEVEL_THRESHOLDS
    return np.where(share < low, 0, np.where(share < high, 1, 2)).astype(np.int64)


@dataclass(frozen=True, eq=False)
class KittiTracks:
    """Rows of a tracking label file: ``frame`` and ``track_id`` per row, the rest as KittiObjects
    (whose ``truncated`` column then holds the integer level)."""

    frame: np.ndarray  # (N,) int
    track_id: np.ndarray  # (N,) int, -1 for DontCare
    objects: KittiObjects

    def __post_init__(self) -> None:
        object.__setattr__(self, "frame", np.asarray(self.frame, dtype=np.int64).reshape(-1))
        object.__setattr__(self, "track_id", np.asarray(self.track_id, dtype=np.int64).reshape(-1))
        n = len(self.objects)
        if self.frame.shape != (n,) or self.track_id.shape != (n,):
            raise ValueError(f"KittiTracks: {len(self.frame)} frames and {len(self.track_id)} track ids "
                             f"for {n} objects")

    @classmethod
    def empty(cls) -> "KittiTracks":
        return cls(np.zeros(0, np.int64), np.zeros(0, np.int64), KittiObjects.empty())

    @classmethod
    def cat(cls, items: Sequence["KittiTracks"]) -> "KittiTracks":
        items = list(items)
        if not items:
            return cls.empty()
        return cls(np.concatenate([t.frame for t in items]), np.concatenate([t.track_id for t in items]),
                   KittiObjects.cat([t.objects for t in items]))

    def __len__(self) -> int:
        return len(self.objects)

    def __getitem__(self, index: Union[slice, np.ndarray, Sequence[int], Sequence[bool]]) -> "KittiTracks":
        index = index if isinstance(index, slice) else np.asarray(index)
        return KittiTracks(self.frame[index], self.track_id[index], self.objects[index])

    def at_frame(self, frame: int) -> "KittiTracks":
        """The rows of one frame, in file order."""
        return self[self.frame == int(frame)]

    def equals(self, other: "KittiTracks", atol: float = 0.0) -> bool:
        return (np.array_equal(self.frame, other.frame) and np.array_equal(self.track_id, other.track_id)
                and self.objects.equals(other.objects, atol))

    def to_lines(self) -> List[str]:
        """Format as tracking label lines (see :func:`format_tracking_line`)."""
        o = self.objects
        return [format_tracking_line(int(self.frame[i]), int(self.track_id[i]), str(o.type[i]),
                                     int(o.truncated[i]), int(o.occluded[i]), float(o.alpha[i]), o.bbox[i],
                                     o.dimensions[i], o.location[i], float(o.rotation_y[i]),
                                     None if o.score is None else float(o.score[i]))
                for i in range(len(self))]


def format_tracking_line(frame: int, track_id: int, type_: str, truncated: int, occluded: int, alpha: float,
                         bbox: Sequence[float], dimensions: Sequence[float], location: Sequence[float],
                         rotation_y: float, score: Optional[float] = None) -> str:
    """One tracking label line in KITTI's formatting (integers, then ``%f`` floats)."""
    parts = [str(int(frame)), str(int(track_id)), type_, str(int(truncated)), str(int(occluded)), f"{alpha:f}"]
    parts += [f"{float(v):f}" for v in (*bbox, *dimensions, *location)]
    parts.append(f"{rotation_y:f}")
    if score is not None:
        parts.append(repr(float(score)))
    return " ".join(parts)


def _number(text: str, k: int, source: Optional[PathLike], lineno: Optional[int]) -> float:
    name = TRACKING_FIELD_NAMES[k]
    try:
        value = float(text)
    except ValueError:
        raise KittiFormatError(source, f"field {k + 1} ({name}) is not a number: {text!r}", lineno) from None
    if not math.isfinite(value):
        raise KittiFormatError(source, f"field {k + 1} ({name}) is not finite: {text!r}", lineno)
    if name in _INT_RANGES:
        low, high = _INT_RANGES[name]
        if value != int(value) or value < low or (high is not None and value > high):
            allowed = f"an integer >= {low}" if high is None else f"an integer in [{low}, {high}]"
            raise KittiFormatError(source, f"field {k + 1} ({name}) must be {allowed}, got {text!r}", lineno)
    return value


def parse_tracking_line(line: str, source: Optional[PathLike] = None,
                        lineno: Optional[int] = None) -> Tuple[int, int, List[object]]:
    """(frame, track_id, [type, truncated, occluded, alpha, bbox, dims, location, rotation_y, score])
    of one line; :class:`KittiFormatError` naming ``source:lineno`` if it is malformed."""
    parts = line.split()
    if len(parts) not in (17, 18):
        raise KittiFormatError(source, f"expected 17 or 18 fields, got {len(parts)}", lineno)
    v = {k: _number(text, k, source, lineno) for k, text in enumerate(parts) if k != 2}
    return int(v[0]), int(v[1]), [
        parts[2], int(v[3]), int(v[4]), v[5], (v[6], v[7], v[8], v[9]), (v[10], v[11], v[12]),
        (v[13], v[14], v[15]), v[16], v.get(17),
    ]


def read_tracking_label(path: PathLike) -> KittiTracks:
    """Read a tracking label (or result) file; an empty file gives zero rows. Rows mixing 17 and
    18 fields are an error, as in :func:`rtm3d_core.kitti.read_label`."""
    path = Path(path)
    text = read_text_file(path, "tracking label")
    frames: List[int] = []
    ids: List[int] = []
    rows: List[List[object]] = []
    for lineno, line in enumerate(text.splitlines(), start=1):
        if not line.strip():
            continue
        frame, track_id, row = parse_tracking_line(line, path, lineno)
        if rows and (row[-1] is None) != (rows[0][-1] is None):
            raise KittiFormatError(path, "17 and 18 fields mixed in one file", lineno)
        frames.append(frame)
        ids.append(track_id)
        rows.append(row)
    if not rows:
        return KittiTracks.empty()
    columns = list(zip(*rows))
    score = None if rows[0][-1] is None else np.array(columns[8], dtype=np.float64)
    objects = KittiObjects(type=np.array(columns[0], dtype=str), truncated=columns[1], occluded=columns[2],
                           alpha=columns[3], bbox=columns[4], dimensions=columns[5], location=columns[6],
                           rotation_y=columns[7], score=score)
    return KittiTracks(frames, ids, objects)


def write_tracking_label(path: PathLike, tracks: KittiTracks) -> None:
    """Write ``tracks`` as a tracking label file (rows in the given order)."""
    Path(path).write_text("".join(line + "\n" for line in tracks.to_lines()))


def write_tracking_calib(path: PathLike, calib: KittiCalib) -> None:
    """Write ``calib`` with the key spelling of KITTI's tracking files (``%.12e`` values)."""
    lines = []
    for key, spelling in TRACKING_CALIB_KEYS:
        value = getattr(calib, key)
        if value is not None:
            lines.append(f"{spelling} " + " ".join(f"{v:.12e}" for v in np.asarray(value).reshape(-1)))
    Path(path).write_text("\n".join(lines) + "\n")


def read_tracking_calib(path: PathLike) -> KittiCalib:
    """Read a tracking calib file (``KEY values`` or ``KEY: values``; tracking or object key names)."""
    path = Path(path)
    text = read_text_file(path, "calib")
    found: Dict[str, np.ndarray] = {}
    for lineno, line in enumerate(text.splitlines(), start=1):
        parts = line.replace(":", " ", 1).split()
        if not parts:
            continue
        key = CALIB_ALIASES.get(parts[0], parts[0])
        if key not in CALIB_SHAPES:
            continue
        try:
            values = np.array([float(v) for v in parts[1:]], dtype=np.float64)
        except ValueError:
            raise KittiFormatError(path, f"{parts[0]}: values are not all numbers", lineno) from None
        shape = CALIB_SHAPES[key]
        if values.size != shape[0] * shape[1] or not np.isfinite(values).all():
            raise KittiFormatError(path, f"{parts[0]}: expected {shape[0] * shape[1]} finite values", lineno)
        found[key] = values.reshape(shape)
    missing = [k for k in CALIB_SHAPES if k not in found and k not in OPTIONAL_KEYS]
    if missing:
        raise KittiFormatError(path, f"missing key(s): {', '.join(missing)}")
    return KittiCalib(**found)


class _BoxLike(Protocol):
    """What :func:`write_tracking_results` reads of a box: the fields of
    :class:`rtm3d_core.core.detection.Detection` (not imported here: core imports this package)."""

    class_name: str
    score: float
    box2d: np.ndarray
    location: np.ndarray
    dimensions: np.ndarray
    rotation_y: float
    alpha: float


class _TrackLike(Protocol):
    """A :class:`rtm3d_core.tracking.Track`: an ``id`` and the filtered ``box``."""

    id: int
    box: _BoxLike


#: One frame's tracked boxes: Track objects or ``(track_id, Detection)`` pairs.
FrameTracks = Tuple[int, Sequence[Union[_TrackLike, Tuple[int, _BoxLike]]]]


def _result_line(frame: int, item: Union[_TrackLike, Tuple[int, _BoxLike]]) -> str:
    track_id, box = (item.id, item.box) if hasattr(item, "box") else item
    if int(track_id) < 0:
        raise ValueError(f"frame {frame}: track id {track_id} is negative (KITTI's -1 is DontCare)")
    # A coasting track has no matched 2D box (NaN); KITTI's format has no "unknown" for it, and
    # readers reject NaN, so it is written as an empty box at the origin (IoU 0 with everything).
    bbox = np.nan_to_num(np.asarray(box.box2d, dtype=np.float64), nan=0.0)
    return format_tracking_line(frame, int(track_id), str(box.class_name), -1, -1, float(box.alpha), bbox,
                                box.dimensions, box.location, float(box.rotation_y), float(box.score))


def write_tracking_results(path: PathLike, frames_tracks: Iterable[FrameTracks]) -> int:
    """Write a KITTI tracking *results* file (``SSSS.txt``, one per sequence); returns the rows written.

    ``frames_tracks`` yields ``(frame_index, items)`` per frame, where each item is a
    :class:`rtm3d_core.tracking.Track` (its ``id`` and filtered ``box``; the box's score is the track
    score) or a ``(track_id, Detection)`` pair. Each item becomes one 18-column line: frame, id, type,
    truncated -1 and occluded -1 (unknown for predictions, as in KITTI's results format), alpha, bbox,
    dimensions, location, rotation_y and score. Frames without items write nothing; parent folders are
    created. Read back with :func:`read_tracking_results`.
    """
    lines = [_result_line(int(frame), item) for frame, items in frames_tracks for item in items]
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("".join(line + "\n" for line in lines))
    return len(lines)


def read_tracking_results(path: PathLike) -> KittiTracks:
    """Read a tracking results file: :func:`read_tracking_label` that requires the 18th (score) column
    (an empty file is zero rows with scores)."""
    tracks = read_tracking_label(path)
    if len(tracks) == 0:
        return KittiTracks(tracks.frame, tracks.track_id, KittiObjects.empty(with_score=True))
    if tracks.objects.score is None:
        raise KittiFormatError(path, "a tracking results file needs the score (18th field) on every line", 1)
    return tracks
