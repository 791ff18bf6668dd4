"""KITTI object benchmark file formats: labels (and predictions), calibration, splits; and the tracking
benchmark's 17-column labels and calib files (:mod:`rtm3d_core.kitti.tracking`)."""
from .calib import KittiCalib, read_calib, write_calib
from .errors import KittiFileNotFoundError, KittiFormatError
from .labels import KITTI_TYPES, KittiObjects, LabelRecord, format_label_line, parse_label_line, read_label, write_label
from .splits import read_split, write_split
from .tracking import (KittiTracks, read_tracking_calib, read_tracking_label, truncation_level,
                       write_tracking_calib, write_tracking_label)

__all__ = [
    "KITTI_TYPES", "KittiCalib", "KittiFileNotFoundError", "KittiFormatError", "KittiObjects", "LabelRecord",
    "format_label_line", "parse_label_line", "read_calib", "read_label", "read_split", "write_calib",
    "write_label", "write_split",
    "KittiTracks", "read_tracking_calib", "read_tracking_label", "truncation_level", "write_tracking_calib",
    "write_tracking_label",
]
