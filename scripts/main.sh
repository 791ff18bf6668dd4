#!/usr/bin/env bash
# The main job on a fresh machine: sets up .venv/ (scripts/setup_env.sh), then the demo:
# a synthetic drive -> rosbag2 bag -> replay through the detector with the demo model ->
# output bag, rendered PNGs and a KITTI-metric summary against the known ground truth (out/demo/).
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
bash "$root/scripts/setup_env.sh"
cd "$root"
exec "$root/.venv/bin/rtm3d-demo" --out "$root/out/demo" "$@"
