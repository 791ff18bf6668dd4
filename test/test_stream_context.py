"""The stream's ground filter and far-field schedule (rtm3d_core.inference.stream_context) and their
wiring into the node's FrameProcessor (settings ground_filter, far_field_schedule, far_field_every)."""
from __future__ import annotations

from types import SimpleNamespace

from pathlib import Path

import numpy as np
import pytest
from std_msgs.msg import Header

import doubles
from msg_adapters import bgr_to_image_msg, projection_to_camera_info
from rtm3d_core.inference.detector import Detector
from rtm3d_core.inference.far_field import FarFieldConfig, FarFieldDecision
from rtm3d_core.inference.far_field_schedule import FarFieldSchedule
from rtm3d_core.inference.settings import PipelineSettings
from rtm3d_core.inference.stream_context import StreamContext
from rtm3d_core.solver.ground import GroundEstimate, GroundPrior
from rtm3d_ros.frame_processor import FrameProcessor

AUTO, RUN, SKIP = FarFieldDecision.AUTO, FarFieldDecision.RUN, FarFieldDecision.SKIP
SHIPPED = Path(__file__).resolve().parents[1] / "models" / "rtm3d_demo.pt"


def _fake_detector(estimate=None):
    """What StreamContext reads of a Detector: its configured ground, far-field pass and view, last estimate."""
    return SimpleNamespace(ground_prior=lambda: GroundPrior(1.65, 0.1), far_field=FarFieldConfig(),
                           far_field_view=lambda size, P: np.array([400.0, 100.0, 840.0, 250.0]), last_ground=estimate)


def test_every_k_decides_by_frame_index_and_a_stamp_jump_restarts_the_count(P2):
    stream = StreamContext(_fake_detector(), schedule=FarFieldSchedule("every_k", 2))
    decisions = []
    for stamp in (0.0, 0.1, 0.2, 0.3, 0.05, 0.15):  # 0.05: the bag looped
        decisions.append(stream.before(stamp, P2, (1242, 375)).far_field)
        stream.after()
    assert decisions == [AUTO, SKIP, AUTO, SKIP, AUTO, SKIP]
    assert stream.before(5.0, P2, (1242, 375)).far_field == AUTO  # a 4.8 s gap: restarted too


def test_every_is_no_scheduler_and_nothing_off_is_not_needed():
    assert not StreamContext(_fake_detector(), schedule=FarFieldSchedule("every")).needed
    assert StreamContext(_fake_detector(), ground_filter=True).needed


def test_the_ground_filter_moves_with_objects_and_not_without(P2):
    detector = _fake_detector()
    stream = StreamContext(detector, ground_filter=True)
    first = stream.before(0.0, P2, (1242, 375)).ground
    assert first is not None and abs(first.height - 1.65) < 1e-9
    assert stream.before(0.0, P2, (1242, 375)).far_field == AUTO
    stream.after()  # no estimate: left as predicted
    assert abs(stream.before(0.1, P2, (1242, 375)).ground.height - 1.65) < 1e-9
    # Three objects whose bottoms say 1.50 m (information 3 / 0.05^2, no pitch terms).
    w = 3 / 0.05 ** 2
    detector.last_ground = GroundEstimate(1.5, 0.03, 3, information=(w, 0.0, 0.0), evidence=(w * 1.5, 0.0))
    stream.after()
    moved = stream.before(0.2, P2, (1242, 375)).ground.height
    assert 1.5 < moved < 1.62, moved


class RecordingDetector(doubles.WrappedDetector):
    """The real detector, recording the context of each call (None: called without one)."""

    def __init__(self, inner) -> None:
        super().__init__(inner)
        self.contexts = []

    def __getattr__(self, name):  # ground_prior, far_field, far_field_view: the real detector's
        return getattr(self.inner, name)

    def detect(self, image, P, decode=None, context=None):
        self.contexts.append(context)
        return self.inner.detect(image, P, decode, context=context)


def _run(tiny_checkpoint, P2, settings: PipelineSettings, frames: int = 4):
    detector = RecordingDetector(Detector.from_checkpoint(tiny_checkpoint))
    detector.configure(settings)  # as build_detector does: the ground plane, the far-field pass
    proc = FrameProcessor(detector, settings)
    assert proc.on_camera_info(projection_to_camera_info(P2, 640, 192, Header())) is None
    rng = np.random.default_rng(0)
    for k in range(frames):
        header = Header(frame_id="cam")
        header.stamp.sec, header.stamp.nanosec = 100, k * 100_000_000
        image = bgr_to_image_msg(rng.integers(40, 200, (192, 640, 3), dtype=np.uint8), header)
        assert not hasattr(proc.process(image), "reason")
    return detector.contexts


def test_frame_processor_passes_the_streams_context_only_when_a_setting_asks(tiny_checkpoint, P2):
    assert _run(tiny_checkpoint, P2, PipelineSettings(), frames=2) == [None, None]  # defaults: today's path
    settings = PipelineSettings(ground_filter=True, far_field_schedule="every_k", far_field_every=2)
    contexts = _run(tiny_checkpoint, P2, settings)
    assert [c.far_field for c in contexts] == [AUTO, SKIP, AUTO, SKIP]
    assert all(c.ground is None for c in contexts)  # an uncalibrated checkpoint has no ground term to filter
    if not SHIPPED.exists():
        pytest.skip(f"{SHIPPED} absent: the calibrated ground term is the shipped model's")
    contexts = _run(SHIPPED, P2, settings, frames=2)
    assert all(c.ground is not None and abs(c.ground.height - 1.65) < 0.2 for c in contexts)
