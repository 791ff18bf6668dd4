"""The tracking evaluation as a table to read and as a JSON-ready dict with every figure.

Ratios (HOTA, DetA, AssA, LocA, MOTA, MOTP, IDF1, ...) are given in percent in both; counts (IDSW, FP,
FN, MT, ...) as integers; ``IDSW_per_100_gt_tracks`` is a rate, not a percentage of anything.
"""
from __future__ import annotations

import dataclasses
from typing import Dict, List, Union

import numpy as np

from rtm3d_core.evaluation.tracking.evaluate import ClassCounts, TrackingResult
from rtm3d_core.evaluation.tracking.hota import ALPHAS

#: Figures that are ratios (reported x 100).
RATIO_FIELDS = frozenset({
    "HOTA", "DetA", "AssA", "LocA", "DetRe", "DetPr", "AssRe", "AssPr", "HOTA(0)", "LocA(0)",
    "MOTA", "MOTP", "MODA", "sMOTA", "CLR_Re", "CLR_Pr", "MTR", "PTR", "MLR", "IDF1", "IDP", "IDR",
})
# (header, figure key, format) of the table's columns after the class name.
_COLUMNS = (
    ("HOTA", "HOTA", "{:6.2f}"), ("DetA", "DetA", "{:6.2f}"), ("AssA", "AssA", "{:6.2f}"), ("LocA", "LocA", "{:6.2f}"),
    ("MOTA", "MOTA", "{:7.2f}"), ("MOTP", "MOTP", "{:6.2f}"), ("IDSW", "IDSW", "{:5d}"),
    ("IDSW/100", "IDSW_per_100_gt_tracks", "{:8.2f}"), ("Frag", "Frag", "{:5d}"), ("MT", "MT", "{:4d}"),
    ("PT", "PT", "{:4d}"), ("ML", "ML", "{:4d}"), ("FP", "FP", "{:6d}"), ("FN", "FN", "{:6d}"),
    ("IDF1", "IDF1", "{:6.2f}"), ("IDP", "IDP", "{:6.2f}"), ("IDR", "IDR", "{:6.2f}"), ("GT", "GT_IDs", "{:5d}"),
)


def in_report_units(figures: Dict[str, float]) -> Dict[str, Union[int, float]]:
    """Ratios x 100, counts as int."""
    return {k: 100.0 * float(v) if k in RATIO_FIELDS else (int(v) if isinstance(v, (int, np.integer)) else float(v))
            for k, v in figures.items()}


# Figures that divide by the ground truth: meaningless for a class with none (MOTA would read -100 x FP).
_PER_GROUND_TRUTH = frozenset({"HOTA", "DetA", "AssA", "LocA", "MOTA", "MOTP", "IDSW_per_100_gt_tracks", "IDF1",
                               "IDR"})


def _row(name: str, counts: ClassCounts) -> str:
    figures = in_report_units(counts.figures())
    cells = []
    for header, key, fmt in _COLUMNS:
        value = figures[key]
        if key in _PER_GROUND_TRUTH and counts.gt_dets == 0:
            text = "n/a"
        else:
            text = fmt.format(int(value) if "d" in fmt else float(value))
        cells.append(text.rjust(max(len(header), len(fmt.format(0)))))
    return f"{name:<11}" + " ".join(cells)


def _heading(result: TrackingResult) -> str:
    config = result.config
    depth = config.rules.max_depth
    frames = sum(next(iter(by_class.values())).clear.frames for by_class in result.per_sequence.values())
    return (f"tracking: {len(result.sequences)} sequences, {frames} frames; similarity {config.similarity.name}; "
            f"depth limit {'none' if depth is None else f'{depth:g} m'}; match at similarity >= "
            f"{config.match_threshold:g}; HOTA averaged over alpha 0.05..0.95")


def format_table(result: TrackingResult) -> str:
    """A readable table: one row per class (combined over the sequences), figures in percent."""
    lines: List[str] = [_heading(result)]
    widths = [max(len(h), len(f.format(0))) for h, _, f in _COLUMNS]
    lines.append(f"{'class':<11}" + " ".join(h.rjust(w) for (h, _, _), w in zip(_COLUMNS, widths)))
    for cls in result.config.classes:
        lines.append(_row(cls, result.combined(cls)) if result.per_sequence else f"{cls:<11}(no sequences)")
    return "\n".join(lines) + "\n"


def _curves(counts: ClassCounts) -> Dict[str, List[float]]:
    curves = {"alpha": [float(a) for a in ALPHAS]}
    curves.update({name: [100.0 * float(v) for v in values] for name, values in counts.hota.per_alpha().items()})
    return curves


def result_to_dict(result: TrackingResult) -> Dict[str, object]:
    """Every figure: per class the combined figures, the HOTA curves over alpha and each sequence's."""
    config = result.config
    classes = {}
    for cls in config.classes:
        combined = result.combined(cls)
        classes[cls] = {**in_report_units(combined.figures()), "per_alpha": _curves(combined),
                        "sequences": {seq: in_report_units(by_class[cls].figures())
                                      for seq, by_class in result.per_sequence.items()}}
    return {
        "units": "ratios in percent, counts as integers",
        "similarity": config.similarity.describe(), "match_threshold": config.match_threshold,
        "rules": dataclasses.asdict(config.rules), "sequences": result.sequences, "classes": classes,
    }
