"""KITTI object benchmark evaluation (devkit semantics) and the overlap measures it uses."""
from .devkit_rules import CLASSES, DIFFICULTIES, MIN_OVERLAP, SETTING_METRICS
from .kitti_eval import Result, evaluate, evaluate_objects, evaluate_stacked, list_frames, load_frames
from .matching import PRCounts, get_thresholds, pr_counts
from .overlaps import StackedFrames, stack_frames
from .pr_curve import average_precision_r11, average_precision_r40, orientation_curve, precision_curve
from .report import format_table, moderate_ap
from .rotated_iou import (bev_corners, bev_iou, bev_iou_pairs, convex_quad_intersection_area, image_box_iou,
                          image_box_overlap_pairs, iou_3d, iou_3d_pairs)

__all__ = [
    "CLASSES", "DIFFICULTIES", "MIN_OVERLAP", "PRCounts", "Result", "SETTING_METRICS", "StackedFrames",
    "average_precision_r11", "average_precision_r40", "bev_corners", "bev_iou", "bev_iou_pairs",
    "convex_quad_intersection_area", "evaluate", "evaluate_objects", "evaluate_stacked", "format_table",
    "get_thresholds", "image_box_iou", "image_box_overlap_pairs", "iou_3d", "iou_3d_pairs", "list_frames",
    "load_frames", "moderate_ap", "orientation_curve", "pr_counts", "precision_curve", "stack_frames",
]
