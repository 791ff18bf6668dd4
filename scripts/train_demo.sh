#!/usr/bin/env bash
# How models/rtm3d_demo.pt was made (CPU, this project's 2-core machine): synthetic scenes from
# rtm3d-synth, then rtm3d-train at a CPU-friendly input size. Paper defaults except where noted:
# 640x192 input (half of 1280x384) and lr 5e-4, so a from-scratch model learns within the CPU hours
# available; the paper trained 300 epochs from ImageNet weights on GPUs.
# Two stages, as it was run in two sessions: 7 epochs (x0.1 after epoch 6), then a resume that raises
# the lr back to 5e-4 for epochs 8-12 and steps it down for epochs 13-14. The shipped file is the
# final epoch's weights without the optimiser state (rtm3d_core.checkpoint strip).
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
data="${1:-$root/runs/synth_train}"
out="${2:-$root/runs/demo}"
bin="$root/.venv/bin"
[ -d "$data/training" ] || "$bin/rtm3d-synth" "$data" --frames 3000 --seed 1000 --val-fraction 0.05
common=(--data "$data" --workers 1 --val-every 1 --val-frames 100)
"$bin/rtm3d-train" "${common[@]}" --out "$out/stage1" --backbone resnet18 --head-width 64 \
  --input-size 640 192 --batch-size 8 --epochs 7 --lr 5e-4 --lr-steps 6 --seed 0
"$bin/rtm3d-train" "${common[@]}" --out "$out/stage2" --resume "$out/stage1/last.pt" \
  --epochs 14 --lr 5e-4 --lr-steps 12
"$bin/python" -m rtm3d_core.checkpoint strip "$out/stage2/last.pt" "$out/rtm3d_demo.pt"
