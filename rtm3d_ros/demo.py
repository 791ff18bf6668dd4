"""rtm3d-demo: the README's main job, end to end on a machine with no camera and no dataset.

1. render a coherent synthetic drive (rtm3d-synth --sequences 1, a seed the demo model never saw):
   one camera moving down a road with the same road users frame after frame, its ego poses, and the
   same frames as a KITTI object root,
2. turn it into a rosbag2 bag of Image + CameraInfo + the ego's Odometry (rtm3d-make-bag --sequence),
3. replay the bag through the Detector with the demo model and the tracker on (rtm3d-replay
   --tracking): an output bag of Detection3DArray / Detection2DArray / MarkerArray / tracks, KITTI
   prediction files, KITTI tracking result files and rendered PNGs,
4. score the predictions against the known ground truth with the KITTI metric (rtm3d-eval), and the
   tracks with the tracking metrics (HOTA, MOTA, IDF1; rtm3d-eval-tracking),
5. draw each frame with its tracks -- boxes labelled with their track ids, a bird's-eye view with
   each track's last 2 s as a trail over the ground (rtm3d_ros.track_video) -- as PNGs and OUT/demo.mp4,
and print a short summary (also written to OUT/summary.json).
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import shutil
import sys
import time
from pathlib import Path
from typing import Optional, Sequence

from rtm3d_core.inference.settings import PipelineSettings, add_setting_options, settings_from_args

DEFAULT_SEED = 424242  # not among the demo model's training seeds
DEMO_SETTINGS = ("checkpoint", "device", "precision", "backend", "far_field_zoom")
#: What a run writes under OUT (removed first, so a shorter run leaves nothing of a longer one).
OUTPUTS = ("synth", "drive_bag", "detections_bag", "predictions", "render", "tracking", "tracks")
TRAIL_S = 2.0  # seconds of each track's past drawn in the bird's-eye view


def run_demo(out: Path, frames: int, seed: int, settings: Optional["PipelineSettings"] = None,
             storage: str = "mcap", progress: bool = True) -> dict:
    """The five steps into ``out``; ``settings``: the node's parameters (default: the node's defaults),
    with tracking turned on."""
    from rtm3d_core.synth.sequences import generate_sequences

    from .make_bag import make_bag
    from .replay import replay
    from .track_video import write_track_video

    t0 = time.perf_counter()
    _clean(out)
    drive = out / "synth"
    print(f"[1/5] rendering a {frames}-frame synthetic drive (seed {seed}) into {drive}", flush=True)
    generate_sequences(drive, sequences=1, frames=frames, seed=seed, val_fraction=0.0, progress=progress)
    print(f"[2/5] writing the drive as a {storage} bag with its odometry: {out / 'drive_bag'}", flush=True)
    made = make_bag(drive, out / "drive_bag", storage=storage, sequence="0000", progress=progress)
    print(f"[3/5] replaying it through the detector and the tracker -> {out / 'detections_bag'}", flush=True)
    settings = dataclasses.replace(settings if settings is not None else PipelineSettings(), tracking=True)
    labels = drive / "object" / "training" / "label_2"
    summary = replay(out / "drive_bag", out / "detections_bag", settings=settings, kitti_out=out / "predictions",
                     render=out / "render", progress=progress, labels=labels, tracking_results=out / "tracking")
    print("[4/5] scoring the detections and the tracks against the rendered ground truth", flush=True)
    table, car = _score_detections(out, labels)
    tracking_table, tracking = _score_tracking(out, drive / "training" / "label_02")
    print(f"[5/5] drawing the tracks: {out / 'tracks'} and {out / 'demo.mp4'}", flush=True)
    video = write_track_video(out / "drive_bag", out / "detections_bag", out / "tracks", out / "demo.mp4",
                              labels_dir=labels, trail_s=TRAIL_S)
    report = {
        "frames": made.frames, "fps": made.rate, "processed": summary.processed, "skipped": len(summary.skipped),
        "detections": summary.detections, "tracked_boxes": summary.track_boxes, "tracks": summary.track_ids,
        "replay_frames_per_second": summary.processed / max(summary.seconds, 1e-9),
        "car_moderate_R40": car, "tracking_car": tracking,
        "outputs": {"input_bag": str(out / "drive_bag"), "output_bag": str(out / "detections_bag"),
                    "predictions": str(out / "predictions"), "render": str(out / "render"),
                    "evaluation": str(out / "evaluation.txt"), "tracking_results": str(out / "tracking"),
                    "tracks": str(out / "tracks"), "video": str(video.video) if video.video else None},
        "seconds": time.perf_counter() - t0,
    }
    (out / "summary.json").write_text(json.dumps(report, indent=1))
    _print_summary(out, report, table, tracking_table)
    return report


def _clean(out: Path) -> None:
    if out.exists():
        for name in OUTPUTS:
            shutil.rmtree(out / name, ignore_errors=True)
        (out / "demo.mp4").unlink(missing_ok=True)
    out.mkdir(parents=True, exist_ok=True)


def _score_detections(out: Path, labels: Path):
    """(table, Car moderate R40 figures) of the KITTI object metric; evaluation.txt/json written."""
    from rtm3d_core.evaluation import evaluate, format_table, moderate_ap

    result = evaluate(labels, out / "predictions")
    table = format_table(result)
    (out / "evaluation.txt").write_text(table + "\n")
    (out / "evaluation.json").write_text(json.dumps(result, indent=1))
    car = {f"{setting}_{metric}": moderate_ap(result, setting, "Car", metric, missing=None)
           for setting, metric in (("loose", "bev"), ("loose", "3d"), ("strict", "2d"), ("strict", "aos"),
                                   ("strict", "bev"), ("strict", "3d"))}
    return table, car


def _score_tracking(out: Path, labels: Path):
    """(table, Car figures: HOTA, MOTA, IDF1 in percent, ID switches) of the tracking metrics;
    ("", None) where rtm3d_core.evaluation.tracking is not there."""
    try:
        from rtm3d_core.evaluation.tracking import evaluate_tracking, format_table
    except ImportError:
        return "", None
    result = evaluate_tracking(labels, out / "tracking", sequences=["0000"])
    table = format_table(result)
    (out / "tracking_evaluation.txt").write_text(table + "\n")
    figures = result.figures("Car")
    car = {name: 100.0 * float(figures[name]) for name in ("HOTA", "MOTA", "IDF1")}
    car["IDSW"] = int(figures["IDSW"])
    return table, car


def _print_summary(out: Path, report: dict, table: str, tracking_table: str) -> None:
    c, t = report["car_moderate_R40"], report["tracking_car"]
    print("\n" + table)
    if tracking_table:
        print("\n" + tracking_table)
    print(f"\nrtm3d demo: {report['frames']} frames, {report['processed']} processed, {report['skipped']} skipped, "
          f"{report['detections']} detections at {report['replay_frames_per_second']:.1f} frames/s; "
          f"{report['tracks']} tracks")
    print(f"Car moderate (R40): loose AP_BEV {c['loose_bev']:.1f}, loose AP3D {c['loose_3d']:.1f}, "
          f"strict AP2D {c['strict_2d']:.1f}, "
          f"AOS {c['strict_aos'] if c['strict_aos'] is None else round(c['strict_aos'], 1)}")
    if t is not None:
        print(f"Car tracking: HOTA {t['HOTA']:.1f}, MOTA {t['MOTA']:.1f}, IDF1 {t['IDF1']:.1f}, "
              f"{t['IDSW']} ID switches")
    video = report["outputs"]["video"]
    print(f"outputs: bag {out / 'detections_bag'}, PNGs {out / 'render'} and {out / 'tracks'}, "
          f"{'video ' + video + ', ' if video else ''}KITTI files {out / 'predictions'} and {out / 'tracking'}, "
          f"summary {out / 'summary.json'} ({report['seconds']:.0f} s)")


def main(argv: Optional[Sequence[str]] = None) -> int:
    p = argparse.ArgumentParser(prog="rtm3d-demo", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", type=Path, default=Path("out/demo"), help="output folder (default out/demo)")
    p.add_argument("--frames", type=int, default=40, help="frames of the drive (default 40, 4 s at 10 Hz)")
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
