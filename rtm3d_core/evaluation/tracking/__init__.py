"""Multi-object tracking evaluation on the KITTI tracking layout: HOTA (DetA, AssA, LocA), CLEAR MOT
(MOTA, MOTP, ID switches, fragmentations, MT/PT/ML), identity metrics (IDF1, IDP, IDR), per class.

Modules, in the order data flows: ``sequences`` (reading label_02-style files), ``rules`` (KITTI's
distractors, DontCare, occlusion / truncation / height / depth filtering), ``similarity`` (2D IoU or
the depth-scaled ground-plane similarity), ``preprocess`` (the rules applied per frame),
``class_sequence`` (what is scored), ``hota``, ``clear_mot``, ``identity`` (the metrics), ``evaluate``
(orchestration and combination over sequences), ``report`` (table and JSON). The command is
``rtm3d-eval-tracking`` (rtm3d_core.cli.eval_tracking). Figures agree with TrackEval's Kitti2DBox
(test/data/tracking_eval).
"""
from rtm3d_core.evaluation.tracking.class_sequence import ClassSequence
from rtm3d_core.evaluation.tracking.clear_mot import ClearCounts, clear_counts
from rtm3d_core.evaluation.tracking.evaluate import (ClassCounts, TrackingEvalConfig, TrackingResult,
                                                     count_class_sequence, evaluate_pair, evaluate_pairs,
                                                     evaluate_tracking)
from rtm3d_core.evaluation.tracking.hota import ALPHAS, HotaCounts, hota_counts
from rtm3d_core.evaluation.tracking.identity import IdentityCounts, identity_counts
from rtm3d_core.evaluation.tracking.preprocess import prepare_class_sequence
from rtm3d_core.evaluation.tracking.report import format_table, result_to_dict
from rtm3d_core.evaluation.tracking.rules import DISTRACTORS, TRACKING_CLASSES, KittiTrackingRules
from rtm3d_core.evaluation.tracking.sequences import SequencePair, list_sequences, read_sequence_pair
from rtm3d_core.evaluation.tracking.similarity import (SIMILARITIES, BoxColumns, BoxIoU2D, GroundCentreSimilarity,
                                                       box_ioa_2d, box_iou_2d, ground_centre_similarity,
                                                       make_similarity)

__all__ = [
    "ALPHAS", "DISTRACTORS", "SIMILARITIES", "TRACKING_CLASSES", "BoxColumns", "BoxIoU2D", "ClassCounts",
    "ClassSequence", "ClearCounts", "GroundCentreSimilarity", "HotaCounts", "IdentityCounts", "KittiTrackingRules",
    "SequencePair", "TrackingEvalConfig", "TrackingResult", "box_ioa_2d", "box_iou_2d", "clear_counts",
    "count_class_sequence", "evaluate_pair", "evaluate_pairs", "evaluate_tracking", "format_table",
    "ground_centre_similarity", "hota_counts", "identity_counts", "list_sequences", "make_similarity",
    "prepare_class_sequence", "read_sequence_pair", "result_to_dict",
]
