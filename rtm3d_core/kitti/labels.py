"""KITTI ``label_2`` files: one object per line, 15 fields (+ a 16th score in predictions).

The fields of a line are::

    type truncated occluded alpha x1 y1 x2 y2 h w l x y z rotation_y [score]

Objects of a frame are held column-wise in :class:`KittiObjects` (numpy arrays of
equal length) instead of a list of per-object records: the evaluator, the target
encoder and the drawing code all work on whole columns (``bbox[:, 3] - bbox[:, 1]``),
and masks select sub-sets (``objs[objs.type == "Car"]``) without Python loops.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Iterable, List, NamedTuple, Optional, Sequence, Tuple, Union

import numpy as np

from .errors import KittiFormatError, PathLike, read_text_file

#: Field names of a label line, in file order (bbox, dimensions, location span several columns).
FIELD_NAMES: Tuple[str, ...] = (
    "type", "truncated", "occluded", "alpha",
    "bbox x1", "bbox y1", "bbox x2", "bbox y2",
    "height", "width", "length",
    "location x", "location y", "location z",
    "rotation_y", "score",
)

#: Object types that appear in KITTI object ground truth.
KITTI_TYPES: Tuple[str, ...] = (
    "Car", "Van", "Truck", "Pedestrian", "Person_sitting", "Cyclist", "Tram", "Misc", "DontCare",
)


class LabelRecord(NamedTuple):
    """One parsed label line (plain Python values), before it is stacked into columns."""

    type: str
    truncated: float
    occluded: int
    alpha: float
    bbox: Tuple[float, float, float, float]
    dimensions: Tuple[float, float, float]  # h, w, l (metres)
    location: Tuple[float, float, float]  # x, y, z of the bottom centre, camera frame (metres)
    rotation_y: float
    score: Optional[float]


def parse_label_line(line: str, source: Optional[PathLike] = None, lineno: Optional[int] = None) -> LabelRecord:
    """Parse one label line; raise :class:`KittiFormatError` naming ``source:lineno`` if bad.

    ``occluded`` is read through ``float`` because prediction writers commonly put
    ``-1`` or ``0.00`` there; the devkit never looks at it for detections.
    """
    parts = line.split()
    if len(parts) not in (15, 16):
        raise KittiFormatError(source, f"expected 15 or 16 fields, got {len(parts)}", lineno)
    values: List[float] = []
    for k, text in enumerate(parts[1:], start=1):
        try:
            value = float(text)
        except ValueError:
            raise KittiFormatError(
                source, f"field {k + 1} ({FIELD_NAMES[k]}) is not a number: {text!r}", lineno) from None
        # float() accepts "nan", "inf", "-Infinity": each would silently skew the evaluation
        # (an inf score ranks first, an inf size overlaps nothing) instead of failing.
        if not math.isfinite(value):
            raise KittiFormatError(source, f"field {k + 1} ({FIELD_NAMES[k]}) is not finite: {text!r}", lineno)
        values.append(value)
    occluded = values[1]
    if occluded != int(occluded):
        raise KittiFormatError(source, f"field 3 (occluded) must be an integer, got {parts[2]!r}", lineno)
    return LabelRecord(
        type=parts[0],
        truncated=values[0],
        occluded=int(occluded),
        alpha=values[2],
        bbox=(values[3], values[4], values[5], values[6]),
        dimensions=(values[7], values[8], values[9]),
        location=(values[10], values[11], values[12]),
        rotation_y=values[13],
        score=values[14] if len(values) == 15 else None,
    )


def _as_float(a: object, shape_tail: Tuple[int, ...]) -> np.ndarray:
    arr = np.asarray(a, dtype=np.float64)
    if arr.size == 0:
        arr = arr.reshape((0,) + shape_tail)
    return arr


@dataclass(frozen=True, eq=False)
class KittiObjects:
    """The objects of one frame (or of several frames concatenated), column-wise.

    All arrays have the same first dimension ``N``. ``score`` is ``None`` for
    ground truth and a float array for predictions. ``dimensions`` keeps KITTI's
    order ``(h, w, l)``; ``location`` is the bottom centre in the rectified camera
    frame (y points down).
    """

    type: np.ndarray  # (N,) str
    truncated: np.ndarray  # (N,) float
    occluded: np.ndarray  # (N,) int
    alpha: np.ndarray  # (N,) float, radians, -10 = unknown
    bbox: np.ndarray  # (N, 4) x1 y1 x2 y2, pixels
    dimensions: np.ndarray  # (N, 3) h w l, metres
    location: np.ndarray  # (N, 3) x y z, metres
    rotation_y: np.ndarray  # (N,) radians
    score: Optional[np.ndarray] = None  # (N,) or None

    def __post_init__(self) -> None:
        # Normalise dtypes/shapes once so that every consumer can rely on them.
        set_ = object.__setattr__
        types = np.asarray(self.type, dtype=str)
        set_(self, "type", types.reshape(-1))
        n = len(self.type)
        set_(self, "truncated", _as_float(self.truncated, ()).reshape(-1))
        set_(self, "occluded", np.asarray(self.occluded, dtype=np.int64).reshape(-1))
        set_(self, "alpha", _as_float(self.alpha, ()).reshape(-1))
        set_(self, "bbox", _as_float(self.bbox, (4,)))
        set_(self, "dimensions", _as_float(self.dimensions, (3,)))
        set_(self, "location", _as_float(self.location, (3,)))
        set_(self, "rotation_y", _as_float(self.rotation_y, ()).reshape(-1))
        if self.score is not None:
            set_(self, "score", _as_float(self.score, ()).reshape(-1))
        expected = {
            "truncated": (n,), "occluded": (n,), "alpha": (n,), "bbox": (n, 4),
            "dimensions": (n, 3), "location": (n, 3), "rotation_y": (n,),
        }
        if self.score is not None:
            expected["score"] = (n,)
        for name, shape in expected.items():
            got = getattr(self, name).shape
            if got != shape:
                raise ValueError(f"KittiObjects.{name} has shape {got}, expected {shape} (N={n} types)")

    # -- construction -------------------------------------------------------------------------
    @classmethod
    def empty(cls, with_score: bool = False) -> "KittiObjects":
        """Zero objects (an empty label file); ``with_score`` for an empty prediction file."""
        return cls(
            type=np.zeros(0, dtype=str), truncated=np.zeros(0), occluded=np.zeros(0, dtype=np.int64),
            alpha=np.zeros(0), bbox=np.zeros((0, 4)), dimensions=np.zeros((0, 3)),
            location=np.zeros((0, 3)), rotation_y=np.zeros(0),
            score=np.zeros(0) if with_score else None,
        )

    @classmethod
    def from_records(cls, records: Sequence[LabelRecord], with_score: Optional[bool] = None) -> "KittiObjects":
        """Stack parsed lines into columns.

        ``with_score`` None: scores kept if every record has one. All records must
        agree on having a score or not (a file mixing both is malformed).
        """
        if not records:
            return cls.empty(with_score=bool(with_score))
        has = [r.score is not None for r in records]
        if with_score is None:
            with_score = all(has)
        if with_score and not all(has):
            raise ValueError("some records have no score")
        return cls(
            type=np.array([r.type for r in records], dtype=str),
            truncated=np.array([r.truncated for r in records], dtype=np.float64),
            occluded=np.array([r.occluded for r in records], dtype=np.int64),
            alpha=np.array([r.alpha for r in records], dtype=np.float64),
            bbox=np.array([r.bbox for r in records], dtype=np.float64),
            dimensions=np.array([r.dimensions for r in records], dtype=np.float64),
            location=np.array([r.location for r in records], dtype=np.float64),
            rotation_y=np.array([r.rotation_y for r in records], dtype=np.float64),
            score=np.array([r.score for r in records], dtype=np.float64) if with_score else None,
        )

    @classmethod
    def cat(cls, items: Sequence["KittiObjects"]) -> "KittiObjects":
        """Concatenate (e.g. several frames); scores kept only if every part has them."""
        items = list(items)
        if not items:
            return cls.empty()
        with_score = all(o.score is not None for o in items)
        return cls(
            type=np.concatenate([o.type for o in items]).astype(str),
            truncated=np.concatenate([o.truncated for o in items]),
            occluded=np.concatenate([o.occluded for o in items]),
            alpha=np.concatenate([o.alpha for o in items]),
            bbox=np.concatenate([o.bbox for o in items]),
            dimensions=np.concatenate([o.dimensions for o in items]),
            location=np.concatenate([o.location for o in items]),
            rotation_y=np.concatenate([o.rotation_y for o in items]),
            score=np.concatenate([o.score for o in items]) if with_score else None,  # type: ignore[misc]
        )

    # -- access -------------------------------------------------------------------------------
    def __len__(self) -> int:
        return int(self.type.shape[0])

    def __getitem__(self, index: Union[int, slice, np.ndarray, Sequence[int], Sequence[bool]]) -> "KittiObjects":
        """Select by boolean mask, index array, slice or int (an int keeps a length-1 container)."""
        if isinstance(index, (int, np.integer)):
            index = slice(int(index), int(index) + 1 if int(index) != -1 else None)
        elif not isinstance(index, slice):
            index = np.asarray(index)
            if index.dtype != bool and index.size == 0:
                index = index.astype(np.int64)
        return KittiObjects(
            type=self.type[index], truncated=self.truncated[index], occluded=self.occluded[index],
            alpha=self.alpha[index], bbox=self.bbox[index], dimensions=self.dimensions[index],
            location=self.location[index], rotation_y=self.rotation_y[index],
            score=None if self.score is None else self.score[index],
        )

    def with_score(self, score: Union[float, np.ndarray]) -> "KittiObjects":
        """A copy carrying ``score`` (scalar broadcast), e.g. to use ground truth as predictions."""
        s = np.broadcast_to(np.asarray(score, dtype=np.float64), (len(self),)).copy()
        return KittiObjects(**{f.name: getattr(self, f.name) for f in fields(self) if f.name != "score"}, score=s)

    def equals(self, other: "KittiObjects", atol: float = 0.0) -> bool:
        """Field-wise equality (``atol`` for the float columns); arrays make ``==`` ambiguous."""
        if len(self) != len(other) or (self.score is None) != (other.score is None):
            return False
        if not np.array_equal(self.type, other.type) or not np.array_equal(self.occluded, other.occluded):
            return False
        for name in ("truncated", "alpha", "bbox", "dimensions", "location", "rotation_y", "score"):
            a, b = getattr(self, name), getattr(other, name)
            if a is None:
                continue
            if not np.allclose(a, b, rtol=0.0, atol=atol):
                return False
        return True

    def to_lines(self) -> List[str]:
        """Format as label lines (see :func:`format_label_line`)."""
        return [
            format_label_line(
                str(self.type[i]), float(self.truncated[i]), int(self.occluded[i]), float(self.alpha[i]),
                self.bbox[i], self.dimensions[i], self.location[i], float(self.rotation_y[i]),
                None if self.score is None else float(self.score[i]),
            )
            for i in range(len(self))
        ]


def format_label_line(type_: str, truncated: float, occluded: int, alpha: float, bbox: Iterable[float],
                      dimensions: Iterable[float], location: Iterable[float], rotation_y: float,
                      score: Optional[float] = None) -> str:
    """One label line in KITTI's own formatting (``%.2f`` fields, integer occlusion).

    The score is written with ``repr`` (shortest exact decimal) instead of ``%.2f``:
    the evaluator ranks detections by score, and rounding would create artificial ties.
    """
    parts = [type_, f"{truncated:.2f}", f"{int(occluded)}", f"{alpha:.2f}"]
    parts += [f"{float(v):.2f}" for v in bbox]
    parts += [f"{float(v):.2f}" for v in dimensions]
    parts += [f"{float(v):.2f}" for v in location]
    parts.append(f"{rotation_y:.2f}")
    if score is not None:
        parts.append(repr(float(score)))
    return " ".join(parts)


def read_label(path: PathLike, require_score: bool = False) -> KittiObjects:
    """Read a label (or prediction) file; an empty file gives zero objects.

    ``require_score=True`` (prediction files) rejects lines without the 16th field,
    as the devkit does. Raises :class:`KittiFileNotFoundError` /
    :class:`KittiFormatError` naming the file and line.
    """
    path = Path(path)
    text = read_text_file(path, "label")
    records: List[LabelRecord] = []
    first_with_score: Optional[bool] = None
    for lineno, line in enumerate(text.splitlines(), start=1):
        if not line.strip():
            continue
        rec = parse_label_line(line, path, lineno)
        has_score = rec.score is not None
        if require_score and not has_score:
            raise KittiFormatError(path, "expected 16 fields (a prediction needs a score), got 15", lineno)
        if first_with_score is None:
            first_with_score = has_score
        elif has_score != first_with_score:
            raise KittiFormatError(
                path, f"{16 if has_score else 15} fields but earlier lines have {16 if first_with_score else 15}",
                lineno)
        records.append(rec)
    return KittiObjects.from_records(records, with_score=True if require_score else first_with_score)


def write_label(path: PathLike, objects: KittiObjects) -> None:
    """Write ``objects`` as a label file (with the score column when ``objects.score`` is set)."""
    lines = objects.to_lines()
    Path(path).write_text("".join(line + "\n" for line in lines))
