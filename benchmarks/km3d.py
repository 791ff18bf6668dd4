"""The authors' released networks (KM3D / RTM3D++ res_18, dla_34) on this machine: load time, network
forward time at their 1280x384 input, and the whole Detector per frame.

    python benchmarks/km3d.py [--res18 model_res18.pth] [--dla34 model_dla34.pth] [--runs 5]
                              [--threads 2] [--archs res_18 dla_34] [--no-onnx] [--frames KITTI_ROOT]

Without a file, one with random weights in their layout and format is written to a temporary folder
(the time does not depend on the weights; these machines cannot download theirs). Per arch, measured
in one run, medians:

* load: ``Detector.from_file`` of their file (read, recognised, converted in memory, built), and of
  the checkpoint ``rtm3d-import`` writes from it;
* forward at 1280x384, batch 1: torch fp32 (NCHW), torch bf16 + channels_last (``precision``
  bf16: native on AMX / AVX512-BF16, emulated and slow elsewhere: the line says which), ONNX Runtime
  fp32 (the rtm3d-export graph);
* the Detector per frame (pre-processing + network + decode + solve) on real KITTI frames
  (``--frames``; default ../shared/kitti_sample if present, else a synthetic 1242x375 frame), one
  network pass and with the far-field pass, fp32: the node's rate without DDS.
"""
from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path
from typing import Dict, List, Optional

import numpy as np
import torch

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
from rtm3d_core.deploy import km3d
from rtm3d_core.inference.detector import Detector
from rtm3d_core.inference.far_field import FarFieldConfig
from rtm3d_core.model import build_model
from rtm3d_core.core.precision import cpu_has_native_bf16 as native_bf16

REPO = Path(__file__).resolve().parents[1]


def random_official_file(arch: str, folder: Path) -> Path:
    """A file of their format and layout with random weights (their training script's save)."""
    torch.manual_seed(0)
    model = build_model(km3d.km3d_config(arch).model)
    path = folder / f"random_{arch}.pth"
    km3d.save_official(str(path), model, arch, epoch=0, data_parallel=True)
    return path


def _median_ms(fn, runs: int, warmup: int = 1) -> float:
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(runs):
        t0 = time.perf_counter()
        fn()
        times.append((time.perf_counter() - t0) * 1e3)
    return statistics.median(times)


def _frames(root: Optional[Path]):
    import cv2

    from rtm3d_core.kitti import read_calib

    if root is not None and (root / "training" / "image_2").is_dir():
        out = []
        for image in sorted((root / "training" / "image_2").glob("*.png")):
            calib = read_calib(root / "training" / "calib" / f"{image.stem}.txt")
            out.append((cv2.imread(str(image)), calib.P2))
        return out, f"{len(out)} KITTI frames of {root}"
    from rtm3d_core.synth.camera import kitti_like_calib

    rng = np.random.default_rng(0)
    return [(rng.integers(0, 255, (375, 1242, 3), dtype=np.uint8), kitti_like_calib().P2)], "a random 1242x375 frame"


def bench(arch: str, path: Path, runs: int, onnx: bool, frames, tmp: Path) -> Dict[str, float]:
    row: Dict[str, float] = {}
    t0 = time.perf_counter()
    fp32 = Detector.from_file(path, precision="fp32")
    row["load official (s)"] = time.perf_counter() - t0
    imported = tmp / f"{arch}.pt"
    from rtm3d_core.deploy.checkpoint import write_payload

    write_payload(str(imported), km3d.convert_checkpoint(torch.load(path, map_location="cpu", weights_only=True),
                                                         str(path)))
    t0 = time.perf_counter()
    Detector.from_file(imported, precision="fp32")
    row["load imported (s)"] = time.perf_counter() - t0
    x = torch.randn(1, 3, 384, 1280)
    with torch.inference_mode():
        row["torch fp32 (ms)"] = _median_ms(lambda: fp32.runner(fp32.precision.prepare_input(x)), runs)
        bf16 = Detector.from_file(path, precision="bf16")
        xb = bf16.precision.prepare_input(x)
        row["torch bf16 (ms)"] = _median_ms(lambda: bf16.runner(xb), max(1, runs // 2 if not native_bf16() else runs))
    if onnx:
        try:
            ort = Detector.from_file(path, backend="onnxruntime")
            row["onnxruntime fp32 (ms)"] = _median_ms(lambda: ort.runner(x), runs)
        except Exception as exc:  # noqa: BLE001 -- reported, the other figures still count
            print(f"  {arch}: ONNX Runtime failed: {type(exc).__name__}: {str(exc).splitlines()[0][:200]}")
    for zoom, name in ((0.0, "detector 1 pass (ms)"), (2.0, "detector far-field (ms)")):
        fp32.far_field = FarFieldConfig(zoom=zoom)
        per_frame: List[float] = []
        for image, P in frames:
            fp32.warm_up((image.shape[1], image.shape[0]), P)
            per_frame.append(_median_ms(lambda: fp32.detect(image, P), max(1, runs // 2), warmup=0))
        row[name] = statistics.median(per_frame)
    return row


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--res18", type=Path, help="their res_18 file (default: random weights in their format)")
    p.add_argument("--dla34", type=Path, help="their dla_34 file (default: random weights in their format)")
    p.add_argument("--archs", nargs="+", default=["res_18", "dla_34"], choices=sorted(km3d.ARCHS))
    p.add_argument("--runs", type=int, default=5)
    p.add_argument("--threads", type=int, default=None, help="torch / ONNX Runtime threads (default: torch's)")
    p.add_argument("--no-onnx", action="store_true")
    p.add_argument("--frames", type=Path, default=REPO.parent / "shared" / "kitti_sample",
                   help="KITTI-layout root whose frames time the Detector (default ../shared/kitti_sample)")
    args = p.parse_args(argv)
    if args.threads:
        torch.set_num_threads(args.threads)
    cpu = "AMX/AVX512-BF16: bf16 native" if native_bf16() else "no AMX/AVX512-BF16: bf16 emulated"
    frames, what = _frames(args.frames)
    print(f"torch {torch.__version__}, {torch.get_num_threads()} threads, {cpu}; Detector on {what}")
    with tempfile.TemporaryDirectory() as tmp:
        for arch in args.archs:
            given = args.res18 if arch == "res_18" else args.dla34
            path = given or random_official_file(arch, Path(tmp))
            row = bench(arch, path, args.runs, not args.no_onnx, frames, Path(tmp))
            print(f"{arch} ({'given file' if given else 'random weights'}):")
            for key, value in row.items():
                print(f"  {key:<26} {value:9.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
