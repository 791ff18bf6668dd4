"""Network forward-time benchmark (paper Table 1/2 'Time' is for the whole pipeline on a 1080Ti).

    python benchmarks/network.py [--size 1280 384] [--runs 5] [--threads N] [--devices cpu cuda]

Prints, per backbone x head width x device, the median forward time of an untrained network
(weights do not change the time) under torch.inference_mode(), batch 1. ``time_forward`` is
importable for other benchmarks (e.g. a pre-processing + decode + solve ratio).
"""
from __future__ import annotations

import argparse
import statistics
import sys
import time
from typing import Dict, List, Sequence, Tuple

import torch

try:
    from rtm3d_core.config import ModelConfig
    from rtm3d_core.model import build_model
except ImportError:  # run as a script from a checkout: put the repository on the path
    import os

    sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    from rtm3d_core.config import ModelConfig
    from rtm3d_core.model import build_model


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def time_forward(
    backbone: str,
    head_width: int,
    size: Tuple[int, int] = (1280, 384),
    device: str = "cpu",
    runs: int = 5,
    warmup: int = 1,
    use_kfpn: bool = True,
) -> Dict[str, float]:
    """Forward time of the network at input ``size`` (W, H), batch 1.

    Returns {"median_ms", "min_ms", "max_ms", "runs"}; ``warmup`` untimed runs come first (CUDA
    kernel selection, CPU allocator warm-up).
    """
    dev = torch.device(device)
    w, h = size
    model = build_model(ModelConfig(backbone=backbone, head_width=head_width, input_size=(w, h), use_kfpn=use_kfpn))
    model.to(dev).eval()
    x = torch.randn(1, 3, h, w, device=dev)
    times: List[float] = []
    with torch.inference_mode():
        for i in range(warmup + runs):
            _sync(dev)
            t0 = time.perf_counter()
            model(x)
            _sync(dev)
            if i >= warmup:
                times.append((time.perf_counter() - t0) * 1e3)
    return {"median_ms": statistics.median(times), "min_ms": min(times), "max_ms": max(times), "runs": float(runs)}


def main(argv: Sequence[str] = ()) -> int:
    p = argparse.ArgumentParser(description="RTM3D network forward-time benchmark")
    p.add_argument("--size", type=int, nargs=2, default=(1280, 384), metavar=("W", "H"))
    p.add_argument("--runs", type=int, default=5)
    p.add_argument("--warmup", type=int, default=1)
    p.add_argument("--threads", type=int, default=None, help="torch CPU threads (default: torch's default)")
    p.add_argument("--backbones", nargs="+", default=["resnet18", "dla34"])
    p.add_argument("--head-widths", type=int, nargs="+", default=[64, 256])
    p.add_argument("--devices", nargs="+", default=None, help="default: cpu, plus cuda when available")
    p.add_argument("--no-kfpn", action="store_true")
    args = p.parse_args(list(argv) or None)
    if args.threads:
        torch.set_num_threads(args.threads)
    devices = args.devices or (["cpu"] + (["cuda"] if torch.cuda.is_available() else []))
    w, h = args.size
    print(f"RTM3D forward, input {w}x{h}, batch 1, KFPN {'off' if args.no_kfpn else 'on'}, "
          f"torch {torch.__version__}, CPU threads {torch.get_num_threads()}, median of {args.runs}")
    if "cuda" in " ".join(devices):
        print(f"CUDA device: {torch.cuda.get_device_name(0)}")
    print(f"{'backbone':<10} {'head':>5} {'device':<7} {'median ms':>10} {'min ms':>8} {'max ms':>8}")
    for device in devices:
        for backbone in args.backbones:
            for hw in args.head_widths:
                r = time_forward(backbone, hw, (w, h), device, args.runs, args.warmup, not args.no_kfpn)
                print(f"{backbone:<10} {hw:>5} {device:<7} {r['median_ms']:>10.1f} {r['min_ms']:>8.1f} {r['max_ms']:>8.1f}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
