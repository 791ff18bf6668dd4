"""Files the package installs to ``share/rtm3d_ros`` (the demo model, the DDS profile), found whether
the package is installed (colcon, the ament index) or run from its source tree."""
from __future__ import annotations

from pathlib import Path
from typing import List

PACKAGE = "rtm3d_ros"


def package_file(folder: str, name: str) -> str:
    """``<share>/<folder>/<name>`` (installed) or ``<repo>/<folder>/<name>`` (source tree) if that file
    exists, else ""."""
    candidates: List[Path] = []
    try:
        from ament_index_python.packages import get_package_share_directory

        candidates.append(Path(get_package_share_directory(PACKAGE)) / folder / name)
    except Exception:  # noqa: BLE001 -- not installed / AMENT_PREFIX_PATH unset: the source tree is all there is
        pass
    candidates.append(Path(__file__).resolve().parents[1] / folder / name)
    for path in candidates:
        if path.is_file():
            return str(path)
    return ""
