#!/usr/bin/env bash
# The main job on a fresh machine: sets up .venv/ (scripts/setup_env.sh), then runs the demo.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
bash "$root/scripts/setup_env.sh"
cd "$root"
exec "$root/.venv/bin/rtm3d-solve-sample" --out "$root/out/solve_sample" "$@"
