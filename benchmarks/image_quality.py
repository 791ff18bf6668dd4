"""The image-quality monitor (rtm3d_core.inference.image_quality) on normal, darkened and covered frames.

    python benchmarks/image_quality.py [--frames 2000] [--seed 5555] \\
        [--checkpoint models/rtm3d_demo.pt --dark-frames 50]

Renders ``--frames`` unseen synthetic street frames in memory (rtm3d-synth's generator, KITTI's camera)
and reports, for the frames as rendered and for the real KITTI sample (../shared/kitti_sample, when
present), the smallest mean brightness and contrast and the largest black share, and how many frames the
monitor flags (the target: none); then the share flagged of the same frames at brightness x 0.5
(valid: should stay low), x 0.10, 0.05, 0.02 and 0, half covered (the lower half black), uniform grey
and black (all should be flagged). With ``--checkpoint``, the detections the model makes on
``--dark-frames`` frames darkened to 0-10 % brightness plus black frames, with the monitor's suppression
and without (the issue-22 target: at most 1 in all, with it).
"""
from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

import cv2
import numpy as np
from tqdm import tqdm

os.environ.setdefault("OMP_NUM_THREADS", "2")
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from rtm3d_core.inference.image_quality import assess
from rtm3d_core.synth.dataset import frame_rng, render_frame

REPO = Path(__file__).resolve().parents[1]


def variants(image: np.ndarray):
    h = image.shape[0]
    covered = image.copy()
    covered[h // 2:] = 0
    yield "x 0.5", (image * 0.5).astype(np.uint8)
    for k in (0.10, 0.05, 0.02, 0.0):
        yield f"x {k:.2f}", (image * k).astype(np.uint8)
    yield "lower half black", covered
    yield "uniform grey", np.full_like(image, 128)
    yield "black", np.zeros_like(image)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--frames", type=int, default=2000)
    p.add_argument("--seed", type=int, default=5555)
    p.add_argument("--checkpoint", type=Path, default=None)
    p.add_argument("--dark-frames", type=int, default=50)
    args = p.parse_args(argv)
    stats, flagged, kinds = [], 0, {}
    variant_flags = {}
    darkened = []
    for i in tqdm(range(args.frames), desc="frames", unit="frame"):
        frame = render_frame(frame_rng(args.seed, i))
        q = assess(frame.image_left)
        stats.append((q.mean, q.contrast, q.black_share))
        if not q.ok:
            flagged += 1
            kinds[q.problem] = kinds.get(q.problem, 0) + 1
        for name, image in variants(frame.image_left):
            variant_flags.setdefault(name, []).append(not assess(image).ok)
        if i < args.dark_frames and args.checkpoint is not None:
            k = (i % 11) / 100.0  # 0 .. 10 % brightness
            darkened.append(((frame.image_left * k).astype(np.uint8), frame.calib.P2))
    s = np.array(stats)
    print(f"{args.frames} synthetic frames (seed {args.seed}): mean brightness min {s[:, 0].min():.1f} / median "
          f"{np.median(s[:, 0]):.1f}, contrast min {s[:, 1].min():.1f} / median {np.median(s[:, 1]):.1f}, black share "
          f"max {s[:, 2].max():.3f}; flagged {flagged} {kinds or ''}")
    sample = REPO.parent / "shared" / "kitti_sample" / "training" / "image_2"
    if sample.is_dir():
        for path in sorted(sample.glob("*.png")):
            q = assess(cv2.imread(str(path)))
            print(f"KITTI {path.stem}: mean {q.mean:.1f}, contrast {q.contrast:.1f}, black share {q.black_share:.3f}, "
                  f"{'flagged: ' + q.message if not q.ok else 'fine'}")
    for name, flags in variant_flags.items():
        print(f"  {name:<18} flagged {100 * np.mean(flags):5.1f} %")
    if args.checkpoint is not None:
        from rtm3d_core.inference.detector import Detector

        detector = Detector.from_file(args.checkpoint)
        darkened += [(np.zeros_like(darkened[0][0]), darkened[0][1])] * 5
        without = with_monitor = 0
        for image, P in tqdm(darkened, desc="dark frames", unit="frame"):
            n = len(detector(image, P))
            without += n
            with_monitor += 0 if not assess(image).ok else n
        print(f"{len(darkened)} frames at 0-10 % brightness and black ({args.checkpoint}): {without} detections "
              f"without the monitor, {with_monitor} with its suppression")
    return 0


if __name__ == "__main__":
    sys.exit(main())
