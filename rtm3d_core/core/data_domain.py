"""Which kind of data a dataset folder holds, so a checkpoint can say what trained it.

``rtm3d-synth`` writes :data:`MARKER` at the root of every folder it renders; training records
``data_domain`` in each checkpoint it writes: ``synthetic`` when the training folder carries the
marker, else ``custom`` (say ``--data-domain kitti`` for KITTI itself). The node warns at start about a
synthetic-only model (rtm3d_core.inference.pipeline.synthetic_only_warning). Kept apart from rtm3d_core.synth so
that reading the marker does not load the renderer.
"""
from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Dict, Union

MARKER = "rtm3d_synth.json"


def write_synthetic_marker(root: Union[str, Path], info: Dict[str, Any]) -> Path:
    """The marker of a folder rtm3d-synth rendered, with ``info`` (seed, frames, camera)."""
    path = Path(root) / MARKER
    path.write_text(json.dumps({"generator": "rtm3d-synth", **info}, indent=1) + "\n")
    return path


def data_domain_of(root: Union[str, Path]) -> str:
    """'synthetic' for a folder rtm3d-synth rendered (its marker), else 'custom'."""
    return "synthetic" if (Path(root) / MARKER).is_file() else "custom"
