"""House rules a reviewer would otherwise check by hand (issue 23): short functions, imports that run
one way, every lint exception explained."""
from __future__ import annotations

import ast
import re
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
PACKAGES = ("rtm3d_core", "msg_adapters", "rtm3d_ros")
MAX_FUNCTION_LINES = 60


def _python_files(*folders: str):
    for folder in folders:
        yield from sorted((REPO / folder).rglob("*.py"))


def test_no_function_in_the_library_node_or_adapters_is_over_60_lines():
    long = []
    for path in _python_files(*PACKAGES):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                length = node.end_lineno - node.lineno + 1
                if length > MAX_FUNCTION_LINES:
                    long.append(f"{path.relative_to(REPO)}:{node.lineno} {node.name} ({length} lines)")
    assert not long, "split these into named steps:\n" + "\n".join(long)


def test_every_noqa_says_why():
    unexplained = []
    for path in _python_files(*PACKAGES, "test", "benchmarks", "launch"):
        for number, line in enumerate(path.read_text().splitlines(), 1):
            if re.search(r"#\s*noqa\b", line) and not re.search(r"#\s*noqa(: [A-Z0-9, ]+)? -- \S", line):
                unexplained.append(f"{path.relative_to(REPO)}:{number}: {line.strip()}")
    assert not unexplained, "a noqa carries its reason after ' -- ':\n" + "\n".join(unexplained)


def test_the_inference_path_imports_neither_the_renderer_nor_training():
    """Loading a Detector (what the node does) must not pull in rtm3d_core.synth or the training code."""
    probe = ("import sys, rtm3d_core.inference.detector, rtm3d_core.inference.pipeline, rtm3d_ros.frame_processor; "
             "print(' '.join(sorted(m for m in sys.modules if m.startswith('rtm3d_core'))))")
    loaded = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, check=True,
                            cwd=REPO).stdout.split()
    forbidden = [m for m in loaded if m.startswith("rtm3d_core.synth") or m in (
        "rtm3d_core.training.train", "rtm3d_core.training.data", "rtm3d_core.training.augment",
        "rtm3d_core.training.targets", "rtm3d_core.training.losses", "rtm3d_core.training.calibrate")]
    assert "rtm3d_core.inference.detector" in loaded and not forbidden, forbidden
