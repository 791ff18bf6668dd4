"""`colcon build` this package into a temporary workspace and check what `ros2 run` looks up."""
from __future__ import annotations

import os
import shutil
import subprocess
import sys
from importlib.metadata import distribution
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
_SKIP_DIRS = {".venv", ".git", "build", "install", "log", "__pycache__", ".pytest_cache", ".hypothesis", "out", "runs"}


def _copy_sources(dst: Path) -> None:
    """The package's source files into ``dst``: what git tracks or would track (not ignored: no runs/,
    .venv/, training data or checkpoints, which can be tens of GB in a working copy), else the tree
    without the usual build and data folders."""
    try:
        listed = subprocess.run(["git", "ls-files", "-z", "--cached", "--others", "--exclude-standard"], cwd=REPO,
                                capture_output=True, check=True, timeout=60).stdout.split(b"\0")
    except (OSError, subprocess.SubprocessError):
        shutil.copytree(REPO, dst,
                        ignore=lambda d, names: [n for n in names if n in _SKIP_DIRS or n.endswith(".egg-info")])
        return
    for name in filter(None, (n.decode() for n in listed)):
        source = REPO / name
        if source.is_file():
            (dst / name).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(source, dst / name)


def _console_scripts():
    return sorted(ep.name for ep in distribution("rtm3d_ros").entry_points if ep.group == "console_scripts")


@pytest.mark.slow
def test_colcon_build_installs_ros2_run_layout(tmp_path):
    colcon = Path(sys.executable).with_name("colcon")
    if not colcon.exists():
        pytest.skip("colcon is not installed in this environment (scripts/setup_env.sh installs it)")
    src = tmp_path / "ws" / "src" / "rtm3d_ros"
    _copy_sources(src)
    # The vendored vision_msgs definitions are built by set-up, not as part of this package.
    (src / "interfaces" / "COLCON_IGNORE").touch()
    env = dict(os.environ)
    prefix = str(Path(sys.executable).parents[1])
    env.update(AMENT_PREFIX_PATH=prefix, CMAKE_PREFIX_PATH=prefix,
               PATH=f"{Path(sys.executable).parent}{os.pathsep}{env.get('PATH', '')}")
    ws = tmp_path / "ws"
    proc = subprocess.run(
        [str(colcon), "--log-base", str(ws / "log"), "build", "--base-paths", str(ws / "src"),
         "--build-base", str(ws / "build"), "--install-base", str(ws / "install")],
        cwd=ws, env=env, capture_output=True, text=True, timeout=600,
    )
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    install = ws / "install" / "rtm3d_ros"
    assert (install / "share" / "ament_index" / "resource_index" / "packages" / "rtm3d_ros").is_file()
    assert (install / "share" / "rtm3d_ros" / "package.xml").is_file()
    scripts = _console_scripts()
    assert scripts, "no console scripts registered"
    for name in scripts:
        exe = install / "lib" / "rtm3d_ros" / name
        assert exe.is_file() and os.access(exe, os.X_OK), f"missing {exe}"
    for folder in ("launch", "config"):
        if any((REPO / folder).glob("*")):
            installed = {p.name for p in (install / "share" / "rtm3d_ros" / folder).glob("*")}
            assert {p.name for p in (REPO / folder).glob("*")} <= installed
    site = list((install / "lib").glob("python3*/site-packages"))
    assert site and all((site[0] / pkg / "__init__.py").is_file()
                        for pkg in ("rtm3d_core", "msg_adapters", "rtm3d_ros"))
