"""KITTI object benchmark file formats: labels (and predictions), calibration, splits."""
from .calib import KittiCalib, read_calib, write_calib
from .errors import KittiFileNotFoundError, KittiFormatError
from .labels import KITTI_TYPES, KittiObjects, LabelRecord, format_label_line, parse_label_line, read_label, write_label
from .splits import read_split, write_split

__all__ = [
    "KITTI_TYPES", "KittiCalib", "KittiFileNotFoundError", "KittiFormatError", "KittiObjects", "LabelRecord",
    "format_label_line", "parse_label_line", "read_calib", "read_label", "read_split", "write_calib",
    "write_label", "write_split",
]
