"""Score tracking results against KITTI tracking ground truth: per class and sequence, the HOTA, CLEAR
MOT and identity counts, combined over sequences by addition (identities never span sequences).

    result = evaluate_tracking("kitti/training/label_02", "out/tracks", config=TrackingEvalConfig())
    result.figures("Car")["HOTA"]  # fraction; report.format_table(result) for a table
"""
from __future__ import annotations

import sys
from dataclasses import dataclass, field
from typing import Dict, Iterable, List, Optional, Sequence, Tuple

from tqdm import tqdm

from rtm3d_core.evaluation.tracking.class_sequence import ClassSequence
from rtm3d_core.evaluation.tracking.clear_mot import ClearCounts, clear_counts
from rtm3d_core.evaluation.tracking.hota import HotaCounts, hota_counts
from rtm3d_core.evaluation.tracking.identity import IdentityCounts, identity_counts
from rtm3d_core.evaluation.tracking.preprocess import prepare_class_sequence
from rtm3d_core.evaluation.tracking.rules import TRACKING_CLASSES, KittiTrackingRules
from rtm3d_core.evaluation.tracking.sequences import SequencePair, read_sequence_pair, sequence_paths
from rtm3d_core.evaluation.tracking.similarity import BoxIoU2D, Similarity
from rtm3d_core.kitti.errors import PathLike


@dataclass(frozen=True)
class TrackingEvalConfig:
    """What to score and how: the classes, the similarity, KITTI's filtering rules (with the optional
    depth limit) and the similarity a CLEAR MOT / IDF1 match needs."""

    classes: Tuple[str, ...] = TRACKING_CLASSES
    similarity: Similarity = field(default_factory=BoxIoU2D)
    rules: KittiTrackingRules = field(default_factory=KittiTrackingRules)
    match_threshold: float = 0.5

    def __post_init__(self) -> None:
        if not self.classes:
            raise ValueError("TrackingEvalConfig: no classes to evaluate")
        if not 0.0 < self.match_threshold <= 1.0:
            raise ValueError(f"TrackingEvalConfig: match_threshold must be in (0, 1], got {self.match_threshold}")


@dataclass(frozen=True)
class ClassCounts:
    """Everything counted for one class over one or more sequences (additive)."""

    hota: HotaCounts
    clear: ClearCounts
    identity: IdentityCounts
    gt_dets: int
    pred_dets: int
    gt_tracks: int
    pred_tracks: int

    def __add__(self, other: "ClassCounts") -> "ClassCounts":
        return ClassCounts(self.hota + other.hota, self.clear + other.clear, self.identity + other.identity,
                           self.gt_dets + other.gt_dets, self.pred_dets + other.pred_dets,
                           self.gt_tracks + other.gt_tracks, self.pred_tracks + other.pred_tracks)

    def figures(self) -> Dict[str, float]:
        """All figures in one flat dict: ratios as fractions, counts as integers."""
        out: Dict[str, float] = {}
        out.update(self.hota.summary())
        out.update(self.clear.summary())
        out.update(self.identity.summary())
        out.update({"GT_dets": self.gt_dets, "Pred_dets": self.pred_dets, "GT_IDs": self.gt_tracks,
                    "Pred_IDs": self.pred_tracks})
        return out


def count_class_sequence(seq: ClassSequence, match_threshold: float = 0.5) -> ClassCounts:
    """The counts of every metric for one class sequence."""
    return ClassCounts(hota=hota_counts(seq), clear=clear_counts(seq, match_threshold),
                       identity=identity_counts(seq, match_threshold), gt_dets=seq.num_gt_dets,
                       pred_dets=seq.num_pred_dets, gt_tracks=seq.num_gt_ids, pred_tracks=seq.num_pred_ids)


@dataclass(frozen=True)
class TrackingResult:
    """Counts per sequence and class (``per_sequence[sequence][class]``), in evaluation order."""

    config: TrackingEvalConfig
    per_sequence: Dict[str, Dict[str, ClassCounts]]

    @property
    def sequences(self) -> List[str]:
        return list(self.per_sequence)

    def combined(self, class_name: str) -> ClassCounts:
        """The counts of ``class_name`` summed over all sequences."""
        parts = [by_class[class_name] for by_class in self.per_sequence.values()]
        if not parts:
            raise KeyError(f"no sequences evaluated for {class_name!r}")
        total = parts[0]
        for part in parts[1:]:
            total = total + part
        return total

    def figures(self, class_name: str) -> Dict[str, float]:
        """The combined figures of a class (fractions and counts, see :meth:`ClassCounts.figures`)."""
        return self.combined(class_name).figures()


def evaluate_pair(pair: SequencePair, config: TrackingEvalConfig) -> Dict[str, ClassCounts]:
    """The counts of every configured class in one sequence."""
    return {cls: count_class_sequence(prepare_class_sequence(pair, cls, config.similarity, config.rules),
                                      config.match_threshold)
            for cls in config.classes}


def evaluate_pairs(pairs: Iterable[SequencePair], config: Optional[TrackingEvalConfig] = None) -> TrackingResult:
    """Score sequences already read (or built in memory)."""
    config = config or TrackingEvalConfig()
    return TrackingResult(config, {pair.name: evaluate_pair(pair, config) for pair in pairs})


def evaluate_tracking(gt_dir: PathLike, pred_dir: PathLike, sequences: Optional[Sequence[str]] = None,
                      config: Optional[TrackingEvalConfig] = None, progress: bool = False) -> TrackingResult:
    """Read and score the sequences (default: every ``*.txt`` of ``gt_dir``); every file is checked to
    exist before any is read. Bad input raises :class:`rtm3d_core.kitti.KittiFormatError`."""
    config = config or TrackingEvalConfig()
    paths = sequence_paths(gt_dir, pred_dir, sequences)
    per_sequence: Dict[str, Dict[str, ClassCounts]] = {}
    for name, gt_path, pred_path in tqdm(paths, desc="rtm3d-eval-tracking", unit="sequence", disable=not progress,
                                         file=sys.stderr, leave=False):
        per_sequence[name] = evaluate_pair(read_sequence_pair(name, gt_path, pred_path), config)
    return TrackingResult(config, per_sequence)
