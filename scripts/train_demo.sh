#!/usr/bin/env bash
# How models/rtm3d_demo.pt was made (CPU, this project's 2-core machine): synthetic scenes from
# rtm3d-synth, then rtm3d-train at a CPU-friendly input size. Paper defaults except where noted:
# 640x192 input (half of 1280x384) and lr 5e-4 with one x0.1 step, so a from-scratch model learns
# within a couple of CPU hours; the paper trained 300 epochs from ImageNet weights on GPUs.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
data="${1:-$root/runs/synth_train}"
out="${2:-$root/runs/demo}"
[ -d "$data/training" ] || "$root/.venv/bin/rtm3d-synth" "$data" --frames 3000 --seed 1000 --val-fraction 0.05
exec "$root/.venv/bin/rtm3d-train" --data "$data" --out "$out" --backbone resnet18 --head-width 64 \
  --input-size 640 192 --batch-size 8 --epochs 7 --lr 5e-4 --lr-steps 6 --workers 1 --seed 0 \
  --val-every 1 --val-frames 100
