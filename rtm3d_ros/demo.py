"""rtm3d-demo: the README's main job, end to end on a machine with no camera and no dataset.

1. render a synthetic drive (rtm3d-synth, a seed the demo model never saw),
2. turn it into a rosbag2 bag of Image + CameraInfo (rtm3d-make-bag),
3. replay the bag through the Detector with the demo model (rtm3d-replay): an output bag of
   Detection3DArray / Detection2DArray / MarkerArray, KITTI prediction files and rendered PNGs,
4. score the predictions against the known ground truth with the KITTI metric (rtm3d-eval),
and print a short summary (also written to OUT/summary.json).
"""
from __future__ import annotations

import argparse
import json
import shutil
import sys
import time
from pathlib import Path
from typing import Optional, Sequence

from rtm3d_core.inference.settings import PipelineSettings, add_setting_options, settings_from_args

DEFAULT_SEED = 424242  # not among the demo model's training seeds
DEMO_SETTINGS = ("checkpoint", "device", "precision", "backend", "far_field_zoom")


def run_demo(out: Path, frames: int, seed: int, settings: Optional["PipelineSettings"] = None,
             storage: str = "mcap", progress: bool = True) -> dict:
    """The four steps into ``out``; ``settings``: the node's parameters (default: the node's defaults)."""
    from rtm3d_core.evaluation import evaluate, format_table, moderate_ap
    from rtm3d_core.synth.dataset import generate_dataset

    from .make_bag import make_bag
    from .replay import replay

    t0 = time.perf_counter()
    if out.exists():
        for name in ("synth", "drive_bag", "detections_bag", "predictions", "render"):
            shutil.rmtree(out / name, ignore_errors=True)
    out.mkdir(parents=True, exist_ok=True)
    print(f"[1/4] rendering {frames} synthetic frames (seed {seed}) into {out / 'synth'}", flush=True)
    generate_dataset(out / "synth", frames=frames, seed=seed, val_fraction=0.0, progress=progress)
    print(f"[2/4] writing the drive as a {storage} bag: {out / 'drive_bag'}", flush=True)
    made = make_bag(out / "synth", out / "drive_bag", storage=storage, progress=progress)
    print(f"[3/4] replaying it through the detector -> {out / 'detections_bag'}", flush=True)
    summary = replay(out / "drive_bag", out / "detections_bag", settings=settings,
                     kitti_out=out / "predictions", render=out / "render", progress=progress,
                     labels=out / "synth" / "training" / "label_2")
    print("[4/4] scoring the detections against the rendered ground truth (KITTI metric)", flush=True)
    result = evaluate(out / "synth" / "training" / "label_2", out / "predictions")
    table = format_table(result)
    (out / "evaluation.txt").write_text(table + "\n")
    (out / "evaluation.json").write_text(json.dumps(result, indent=1))
    report = {
        "frames": made.frames,
        "processed": summary.processed,
        "skipped": len(summary.skipped),
        "detections": summary.detections,
        "replay_frames_per_second": summary.processed / max(summary.seconds, 1e-9),
        "car_moderate_R40": {f"{setting}_{metric}": moderate_ap(result, setting, "Car", metric, missing=None)
                             for setting, metric in (("loose", "bev"), ("loose", "3d"), ("strict", "2d"),
                                                     ("strict", "aos"), ("strict", "bev"), ("strict", "3d"))},
        "outputs": {"input_bag": str(out / "drive_bag"), "output_bag": str(out / "detections_bag"),
                    "predictions": str(out / "predictions"), "render": str(out / "render"),
                    "evaluation": str(out / "evaluation.txt")},
        "seconds": time.perf_counter() - t0,
    }
    (out / "summary.json").write_text(json.dumps(report, indent=1))
    c = report["car_moderate_R40"]
    print("\n" + table)
    print(f"\nrtm3d demo: {report['frames']} frames, {report['processed']} processed, {report['skipped']} skipped, "
          f"{report['detections']} detections at {report['replay_frames_per_second']:.1f} frames/s")
    print(f"Car moderate (R40): loose AP_BEV {c['loose_bev']:.1f}, loose AP3D {c['loose_3d']:.1f}, "
          f"strict AP2D {c['strict_2d']:.1f}, "
          f"AOS {c['strict_aos'] if c['strict_aos'] is None else round(c['strict_aos'], 1)}")
    print(f"outputs: bag {out / 'detections_bag'}, PNGs {out / 'render'}, KITTI files {out / 'predictions'}, "
          f"summary {out / 'summary.json'} ({report['seconds']:.0f} s)")
    return report


def main(argv: Optional[Sequence[str]] = None) -> int:
    p = argparse.ArgumentParser(prog="rtm3d-demo", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", type=Path, default=Path("out/demo"), help="output folder (default out/demo)")
    p.add_argument("--frames", type=int, default=40, help="synthetic frames (default 40, 4 s at 10 Hz)")
    p.add_argument("--seed", type=int, default=DEFAULT_SEED, help=f"scene seed (default {DEFAULT_SEED})")
    p.add_argument("--storage", choices=["sqlite3", "mcap"], default="mcap", help="bag storage (default mcap)")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    add_setting_options(p.add_argument_group("the node's parameters (rtm3d_core.inference.settings)"), DEMO_SETTINGS)
    args = p.parse_args(argv)
    if args.frames < 1:
        p.error("--frames must be at least 1")
    from rtm3d_core.kitti import KittiFormatError

    from .bags import BagError
    from .replay import ReplayError

    try:
        settings = settings_from_args(args, DEMO_SETTINGS)
        run_demo(args.out, args.frames, args.seed, settings, args.storage, not args.quiet)
    except (ReplayError, BagError, KittiFormatError, OSError, ValueError) as exc:
        print(f"rtm3d-demo: {exc}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
