#!/usr/bin/env bash
# The whole test suite on a fresh machine: sets up .venv/ (scripts/setup_env.sh), then ruff, then pytest.
# CI=true (as in .ci/run) runs the `slow` set in reduced size; pass extra pytest args through.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
bash "$root/scripts/setup_env.sh"
cd "$root"
export OMP_NUM_THREADS="${OMP_NUM_THREADS:-2}"
# The linter first (ruff.toml: pyflakes, pycodestyle, lines <= 120, every noqa used): seconds.
"$root/.venv/bin/ruff" check --no-cache "$root"
exec "$root/.venv/bin/python" -m pytest -q -p no:cacheprovider "$@"
