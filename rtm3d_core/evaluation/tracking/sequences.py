"""Reading the sequences to score: a ground-truth folder of KITTI tracking ``label_02/SSSS.txt``
files and a prediction folder with one results file of the same name per sequence.

Predictions use the same columns (KITTI's tracking results format: the 18th is the score, which the
metrics do not use; 17 columns are accepted as well). A frame missing from a file has no boxes; the
sequence spans frame 0 to the last frame of either file, so a prediction after the last labelled
frame is a false positive. Every sequence needs its results file (an empty file: nothing tracked).
A track id used twice in one frame for one type is an error, as in TrackEval.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import List, Optional, Sequence, Tuple

import numpy as np

from rtm3d_core.kitti.errors import KittiFileNotFoundError, KittiFormatError, PathLike
from rtm3d_core.kitti.tracking import KittiTracks, read_tracking_label


@dataclass(frozen=True, eq=False)
class SequencePair:
    """One sequence's ground truth and predictions, as read."""

    name: str
    gt: KittiTracks
    pred: KittiTracks

    @property
    def num_frames(self) -> int:
        last = [int(t.frame.max()) for t in (self.gt, self.pred) if len(t)]
        return max(last) + 1 if last else 0


def _folder(path: PathLike, what: str) -> Path:
    path = Path(path)
    if not path.exists():
        raise KittiFileNotFoundError(path, f"no such folder ({what})")
    if not path.is_dir():
        raise KittiFormatError(path, f"is not a folder ({what})")
    return path


def list_sequences(gt_dir: PathLike) -> List[str]:
    """The sequence names (file stems) of the ``*.txt`` files of a label folder, sorted."""
    gt_dir = _folder(gt_dir, "ground truth")
    names = sorted(p.stem for p in gt_dir.glob("*.txt") if p.is_file())
    if not names:
        raise KittiFormatError(gt_dir, "no sequence files (SSSS.txt) in the ground-truth folder")
    return names


def sequence_paths(gt_dir: PathLike, pred_dir: PathLike,
                   sequences: Optional[Sequence[str]] = None) -> List[Tuple[str, Path, Path]]:
    """``(name, gt file, prediction file)`` per sequence, every file checked to exist up front so that
    a missing one fails before any scoring. ``sequences`` default: all of ``gt_dir``."""
    gt_dir = _folder(gt_dir, "ground truth")
    pred_dir = _folder(pred_dir, "predictions")
    names = list_sequences(gt_dir) if sequences is None else [str(s) for s in sequences]
    out = []
    for name in names:
        gt_path, pred_path = gt_dir / f"{name}.txt", pred_dir / f"{name}.txt"
        if not gt_path.is_file():
            raise KittiFileNotFoundError(gt_path, "no such ground-truth sequence file")
        if not pred_path.is_file():
            raise KittiFileNotFoundError(pred_path, "no results file for this sequence (an empty file: no tracks)")
        out.append((name, gt_path, pred_path))
    return out


def _line_of_row(path: Path, row: int) -> int:
    """The 1-based line of the ``row``-th non-empty line (the reader skips blank lines)."""
    seen = -1
    for lineno, line in enumerate(path.read_text().splitlines(), start=1):
        seen += bool(line.strip())
        if seen == row:
            return lineno
    return row + 1


def check_unique_ids(tracks: KittiTracks, path: Path) -> None:
    """Raise :class:`KittiFormatError` at the first row whose (frame, type, track id) came before."""
    rows = np.flatnonzero(tracks.track_id >= 0)
    if rows.size < 2:
        return
    _, type_code = np.unique(np.char.lower(tracks.objects.type[rows]), return_inverse=True)
    keys = np.stack([tracks.frame[rows], type_code.reshape(-1), tracks.track_id[rows]], axis=1)
    _, first, counts = np.unique(keys, axis=0, return_index=True, return_counts=True)
    if counts.max() == 1:
        return
    repeated = np.setdiff1d(np.arange(rows.size), first)[0]
    row = int(rows[repeated])
    raise KittiFormatError(path, f"frame {int(tracks.frame[row])}: track id {int(tracks.track_id[row])} "
                                 f"({tracks.objects.type[row]}) appears twice in the frame", _line_of_row(path, row))


def read_sequence_pair(name: str, gt_path: PathLike, pred_path: PathLike) -> SequencePair:
    """Read and check one sequence's two files."""
    gt_path, pred_path = Path(gt_path), Path(pred_path)
    gt = read_tracking_label(gt_path)
    pred = read_tracking_label(pred_path)
    check_unique_ids(gt, gt_path)
    check_unique_ids(pred, pred_path)
    return SequencePair(name=name, gt=gt, pred=pred)
