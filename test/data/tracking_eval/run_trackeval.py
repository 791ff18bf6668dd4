"""Score the stored case with TrackEval (an independent implementation) and write its figures to
``expected_trackeval.json``, which test/test_eval_tracking.py compares ours with (see README.md here).

    python run_trackeval.py TRACKEVAL_DIR CASE_DIR OUT_JSON [COMMIT]

TRACKEVAL_DIR is a checkout of JonathonLuiten/TrackEval (outside this repository; it needs numpy < 1.24
for its np.float / np.int / np.bool, and scipy). Its Kitti2DBox scores Car and Pedestrian only; for
Cyclist the checkout gets two lines (README.md). The case is laid out the way Kitti2DBox expects it
(gt/label_02 + gt/evaluate_tracking.seqmap.training, trackers/<name>/data) in a temporary folder.
"""
from __future__ import annotations

import json
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

CLASSES = ("car", "pedestrian", "cyclist")
HOTA_FIELDS = ("HOTA", "DetA", "AssA", "LocA", "DetRe", "DetPr", "AssRe", "AssPr")
CLEAR_FIELDS = ("MOTA", "MOTP", "IDSW", "Frag", "MT", "PT", "ML", "CLR_TP", "CLR_FP", "CLR_FN")
IDENTITY_FIELDS = ("IDF1", "IDP", "IDR", "IDTP", "IDFP", "IDFN")


def _layout(case: Path, root: Path) -> None:
    gt, data = root / "gt", root / "trackers" / "ours" / "data"
    shutil.copytree(case / "label_02", gt / "label_02")
    shutil.copytree(case / "pred", data)
    rows = []
    for path in sorted((gt / "label_02").glob("*.txt")):
        last = max(int(line.split()[0]) for line in path.read_text().splitlines() if line.strip())
        rows.append(f"{path.stem} empty 000000 {last + 1:06d}")
    (gt / "evaluate_tracking.seqmap.training").write_text("\n".join(rows) + "\n")


def _figures(res: dict) -> dict:
    hota, clear, identity = res["HOTA"], res["CLEAR"], res["Identity"]
    out = {k: float(hota[k].mean()) for k in HOTA_FIELDS}
    out.update({f"{k}_per_alpha": [float(v) for v in hota[k]] for k in ("HOTA", "DetA", "AssA", "LocA")})
    out.update({k: float(clear[k]) for k in CLEAR_FIELDS})
    out.update({k: float(identity[k]) for k in IDENTITY_FIELDS})
    return out


def main(trackeval_dir: str, case_dir: str, out_json: str, commit: str = "") -> None:
    sys.path.insert(0, trackeval_dir)
    import trackeval

    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        _layout(Path(case_dir), root)
        dataset = trackeval.datasets.Kitti2DBox({
            "GT_FOLDER": str(root / "gt"), "TRACKERS_FOLDER": str(root / "trackers"),
            "CLASSES_TO_EVAL": list(CLASSES), "SPLIT_TO_EVAL": "training", "PRINT_CONFIG": False})
        evaluator = trackeval.Evaluator({"USE_PARALLEL": False, "PRINT_RESULTS": False, "PRINT_CONFIG": False,
                                         "TIME_PROGRESS": False, "OUTPUT_SUMMARY": False, "OUTPUT_DETAILED": False,
                                         "PLOT_CURVES": False})
        metrics = [trackeval.metrics.HOTA(), trackeval.metrics.CLEAR({"PRINT_CONFIG": False}),
                   trackeval.metrics.Identity({"PRINT_CONFIG": False})]
        results, _ = evaluator.evaluate([dataset], metrics)
    per_seq = results["Kitti2DBox"]["ours"]
    # COMMIT names the TrackEval version when the folder is an export without git metadata.
    commit = commit or subprocess.run(["git", "-C", trackeval_dir, "rev-parse", "HEAD"], capture_output=True,
                                      text=True).stdout.strip() or "unknown"
    expected = {"source": "TrackEval (JonathonLuiten/TrackEval) Kitti2DBox, HOTA + CLEAR + Identity",
                "trackeval_commit": commit, "units": "fractions and counts, as TrackEval returns them",
                "classes": {cls: {seq: _figures(per_seq[seq][cls]) for seq in per_seq} for cls in CLASSES}}
    Path(out_json).write_text(json.dumps(expected, indent=1) + "\n")


if __name__ == "__main__":
    main(*sys.argv[1:5])
