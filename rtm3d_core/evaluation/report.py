"""Human-readable table of an evaluation result (the dict of :func:`evaluate_objects`)."""
from __future__ import annotations

from typing import List, Mapping, Optional, Sequence

from . import devkit_rules as rules

_LABELS = {"2d": "AP2D", "aos": "AOS", "bev": "AP_BEV", "3d": "AP3D"}


def moderate_ap(result: Mapping, setting: str, cls: str, metric: str, recall: str = "R40",
                difficulty: int = 1, missing: Optional[float] = 0.0) -> Optional[float]:
    """One cell of an evaluator result: ``setting`` (strict | loose), class, metric (2d, aos, bev, 3d),
    R40 or R11, difficulty (0 easy, 1 moderate, 2 hard); ``missing`` where the class has no ground truth."""
    value = result[setting][cls][metric][recall][difficulty]
    return missing if value is None else float(value)


def _fmt(values: Sequence[Optional[float]]) -> str:
    return " ".join(f"{'n/a':>8}" if v is None else f"{v:8.2f}" for v in values)


def format_table(result: Mapping) -> str:
    """One block per class and setting: rows = metrics, columns = easy/moderate/hard for R11 and R40."""
    diff = " ".join(f"{d:>8}" for d in rules.DIFFICULTIES)
    lines: List[str] = []
    for setting, metrics in rules.SETTING_METRICS.items():
        for cls in rules.CLASSES:
            if cls not in result.get(setting, {}):
                continue
            k = rules.class_index(cls)
            ious = ", ".join(
                f"{m.upper()} {rules.MIN_OVERLAP[setting][m][k]:.2f}" for m in rules.OVERLAP_METRICS
                if m in metrics or (m == "2d" and "aos" in metrics))
            lines.append(f"{cls} ({setting}; IoU > {ious})")
            lines.append(f"  {'':8} R11 {diff}  |  R40 {diff}")
            for m in metrics:
                entry = result[setting][cls][m]
                lines.append(f"  {_LABELS[m]:8}     {_fmt(entry['R11'])}  |      {_fmt(entry['R40'])}")
            lines.append("")
    return "\n".join(lines).rstrip() + "\n"
