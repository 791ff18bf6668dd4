#!/usr/bin/env bash
# The main job on a fresh machine: sets up .venv/ (scripts/setup_env.sh), then the demo:
# a coherent synthetic drive -> rosbag2 bag (images, camera info, odometry) -> replay through the
# detector with the demo model and the tracker -> output bag, rendered PNGs, track pictures with ids
# and trails, out/demo/demo.mp4, and KITTI detection and tracking scores against the known ground truth.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
bash "$root/scripts/setup_env.sh"
cd "$root"
exec "$root/.venv/bin/rtm3d-demo" --out "$root/out/demo" "$@"
