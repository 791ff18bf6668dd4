"""Training throughput on this machine: images/s and the share of step time spent waiting for data,
fp32 vs bf16 (+ channels_last), with and without the in-memory image cache, in one run.

    .venv/bin/python benchmarks/training.py --data SYNTH_ROOT [--split train] [--frames 300] [--steps 20]

Each configuration trains ``--steps`` optimiser steps of batch ``--batch-size`` (default 8) at
``--input-size`` (default 640x192, the demo model's) from the same untrained ResNet-18 with one
DataLoader worker, as scripts/train_demo.sh does, and reports rtm3d-train's own epoch figures.
"""
from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from rtm3d_core.core.config import RTM3DConfig
from rtm3d_core.training.data import resolve_split
from rtm3d_core.training.train import TrainOptions, train


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--data", type=Path, required=True)
    p.add_argument("--split", default="train")
    p.add_argument("--frames", type=int, default=300, help="use the first N frames of the split (the cache holds them)")
    p.add_argument("--steps", type=int, default=20)
    p.add_argument("--batch-size", type=int, default=8)
    p.add_argument("--input-size", type=int, nargs=2, default=(640, 192))
    p.add_argument("--workers", type=int, default=1)
    args = p.parse_args(argv)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        split = Path(tmp) / "frames.txt"
        split.write_text("\n".join(resolve_split(args.data, args.split)[: args.frames]) + "\n")
        for precision, cache in (("fp32", True), ("bf16", False), ("bf16", True)):
            cfg = RTM3DConfig()
            cfg.model.input_size = tuple(args.input_size)
            cfg.train.batch_size = args.batch_size
            cfg.train.num_workers = args.workers
            cfg.train.epochs = 1
            opts = TrainOptions(data=args.data, out=Path(tmp) / f"{precision}_{cache}", train_split=str(split),
                                val_split=None, precision=precision, cache_images=cache, max_steps=args.steps,
                                progress=False, calibrate=False)
            last = train(cfg, opts)
            rows.append((precision, cache, last["images_per_s"], last["data_wait"], last["seconds"] / args.steps))
    print(f"\ntraining, batch {args.batch_size} at {args.input_size[0]}x{args.input_size[1]}, {args.steps} steps, "
          f"{args.workers} worker(s)")
    print(f"{'precision':<10}{'image cache':<13}{'images/s':>9}{'s/step':>8}{'data wait':>11}")
    for precision, cache, ips, wait, sps in rows:
        print(f"{precision:<10}{'yes' if cache else 'no':<13}{ips:>9.2f}{sps:>8.2f}{100 * wait:>10.1f}%")
    print(f"bf16 + cache vs fp32: {rows[2][2] / rows[0][2]:.2f}x images/s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
