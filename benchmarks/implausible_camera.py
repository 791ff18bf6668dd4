"""Peak memory of a huge frame from a camera with an implausible focal length (issue 22, defect 5).

    python benchmarks/implausible_camera.py [--checkpoint models/rtm3d_demo.pt]

Runs the Detector once on a 4000x3000 frame of a plausible camera (fx = 2000 px: the baseline), then on
the same frame with fx = 100, 40 and 10 px, and prints for each whether it was processed (with the
enlargement) or refused, and the peak RSS over that baseline (target: at most 1 GB).
"""
from __future__ import annotations

import argparse
import resource
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from rtm3d_core.inference.detector import Detector


def _peak_mib() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--checkpoint", type=Path, default=Path(__file__).resolve().parents[1] / "models" / "rtm3d_demo.pt")
    args = p.parse_args(argv)
    detector = Detector.from_file(args.checkpoint, precision="fp32")
    image = np.random.default_rng(0).integers(0, 255, (3000, 4000, 3), dtype=np.uint8)
    plausible = np.array([[2000.0, 0, 2000, 0], [0, 2000.0, 1500, 0], [0, 0, 1, 0]])
    detector.detect(image, plausible)
    base = _peak_mib()
    for fx in (100.0, 40.0, 10.0):
        P = plausible.copy()
        P[0, 0] = P[1, 1] = fx
        try:
            detector.detect(image, P)
            t = detector.input_transform((4000, 3000), P)
            what = f"processed: enlarged {t.scale:.1f}x into {t.input_size[0]}x{t.input_size[1]}"
        except ValueError as exc:
            what = f"refused: {type(exc).__name__}: {exc}"
        peak = _peak_mib()
        print(f"fx {fx:5.0f} px: {what}; peak RSS {peak:.0f} MiB, "
              f"{peak - base:+.0f} MiB over the baseline ({base:.0f} MiB)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
