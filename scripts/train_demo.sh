#!/usr/bin/env bash
# How models/rtm3d_demo.pt was made (CPU, this project's 2-core machine): synthetic scenes from
# rtm3d-synth, then rtm3d-train at a CPU-friendly input size. Paper defaults except where noted:
# 640x192 input (half of 1280x384) and lr 5e-4, so a from-scratch model learns within the CPU hours
# available; the paper trained 300 epochs from ImageNet weights on GPUs.
# Stages 1-2 (fp32, two sessions): 7 epochs (x0.1 after epoch 6), then a resume that raises the lr back
# to 5e-4 for epochs 8-12 and steps it down for epochs 13-14 - the model shipped before issue 10.
# Stage 3 (bf16 + channels_last, issue 10): fine-tune from stage 2 with the 18-channel per-keypoint
# vertex offset head (new, the rest of the weights carried over by --init-from) and the depth loss
# weight 1.0: 19 epochs, lr 5e-4, x0.1 after epoch 16. (It was run as 2 + 5 + 12 epochs with --resume,
# the same schedule.) Training ends by measuring the solver's sigmas on the val split (then
# recalibrated on all 150 val frames).
# Stage 4 (more data, issue 10): 12000 frames of the same generator (seed 1000; the first 3000 are
# stage 1-3's), resumed from stage 3 at epoch 20 with a fresh Adam: lr 2e-4 for epochs 20-22, 2e-5 for
# epoch 23 (run as 20-22, then a resume with --epochs 23 --lr-steps 22), then calibrated on the 600
# val frames.
# Stage 5 (issue 10): stage 4's last checkpoint (with its Adam state) resumed on the same data: lr 2e-4
# again for epochs 24-26, 2e-5 for epoch 27 (run as 24-25, then a resume with --epochs 27 --lr-steps 26),
# then calibrated on the 600 val frames. The shipped file is the final epoch's weights without the
# optimiser state. Stage 6 trained nothing: the calibration below, run again with this release's
# rtm3d-calibrate, adds the per-image ground spreads (rtm3d_core.solver.ground) to the same weights.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
data="${1:-$root/runs/synth_train}"
out="${2:-$root/runs/demo}"
bin="$root/.venv/bin"
big="${3:-$root/runs/synth_train12k}"
[ -d "$data/training" ] || "$bin/rtm3d-synth" "$data" --frames 3000 --seed 1000 --val-fraction 0.05
[ -d "$big/training" ] || "$bin/rtm3d-synth" "$big" --frames 12000 --seed 1000 --val-fraction 0.05
common=(--data "$data" --workers 1 --val-every 1 --val-frames 100)
"$bin/rtm3d-train" "${common[@]}" --out "$out/stage1" --backbone resnet18 --head-width 64 \
  --input-size 640 192 --batch-size 8 --epochs 7 --lr 5e-4 --lr-steps 6 --seed 0 --precision fp32 --shared-vertex-offset \
  --depth-weight 0.1
"$bin/rtm3d-train" "${common[@]}" --out "$out/stage2" --resume "$out/stage1/last.pt" \
  --epochs 14 --lr 5e-4 --lr-steps 12 --precision fp32
"$bin/rtm3d-train" "${common[@]}" --out "$out/stage3" --init-from "$out/stage2/last.pt" --backbone resnet18 \
  --head-width 64 --input-size 640 192 --batch-size 8 --epochs 19 --lr 5e-4 --lr-steps 16 --seed 0
"$bin/rtm3d-checkpoint" strip "$out/stage3/last.pt" "$out/stage3/weights.pt"  # fresh Adam
"$bin/rtm3d-train" --data "$big" --workers 1 --val-every 1 --val-frames 100 --out "$out/stage4" \
  --resume "$out/stage3/weights.pt" --epochs 23 --lr 2e-4 --lr-steps 22
"$bin/rtm3d-train" --data "$big" --workers 1 --val-every 1 --val-frames 100 --out "$out/stage4" \
  --resume "$out/stage4/last.pt" --epochs 27 --lr 2e-4 --lr-steps 26
"$bin/rtm3d-checkpoint" strip "$out/stage4/last.pt" "$out/rtm3d_demo.pt"
"$bin/rtm3d-calibrate" "$out/rtm3d_demo.pt" --data "$big" --split val
