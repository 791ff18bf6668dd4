"""One way to build the pipeline: settings + a model file -> a Detector and its per-frame decoding.

The node, the lifecycle node, ``rtm3d-replay``, ``rtm3d-detect``, ``rtm3d-demo`` and the benchmarks all
call :func:`build_detector` with a :class:`rtm3d_core.inference.settings.PipelineSettings`, and decode each
frame with :func:`frame_decode`, so the same parameters give the same boxes whichever entry point
ran them. :class:`DetectorInterface` is everything those callers use of a detector: the real
:class:`rtm3d_core.inference.detector.Detector` and every test double implement it.
"""
from __future__ import annotations

from dataclasses import replace
from pathlib import Path
from typing import Any, Dict, List, Optional, Protocol, Sequence, Tuple, Union, runtime_checkable

import numpy as np

from rtm3d_core.core.config import DecodeConfig, RTM3DConfig
from rtm3d_core.core.detection import Detection
from rtm3d_core.solver.ground import GroundEstimate
from rtm3d_core.inference.settings import PipelineSettings

__all__ = ["DetectorInterface", "build_detector", "frame_decode", "resolve_threshold", "synthetic_only_warning"]


@runtime_checkable
class DetectorInterface(Protocol):
    """What the node, the FrameProcessor and rtm3d-replay need of a detector."""

    class_names: Sequence[str]
    config: RTM3DConfig  # the checkpoint's: its decode settings are each frame's base
    last_ground: Optional[GroundEstimate]  # the last frame's ground estimate (None: none made)

    @property
    def backend_description(self) -> str:
        """One phrase for logs and /diagnostics: the runtime and its precision or provider."""

    @property
    def precision_description(self) -> str:
        """'fp32 channels_last (auto: cpu none)': the network's precision and why."""

    @property
    def device_description(self) -> str:
        """'cpu', 'cuda:0 (NVIDIA H100)': the diagnostics' hardware id."""

    def configure(self, settings: PipelineSettings) -> List[str]:
        """Apply the pipeline settings that shape every frame (far field, camera height, ground);
        returns what was set, one line each, for the log."""

    def detect(self, image_bgr: np.ndarray, P: np.ndarray,
               decode: Optional[DecodeConfig] = None) -> Tuple[List[Detection], Dict[str, float]]:
        """Detections obeying ``decode`` (thresholds, max_detections, classes), and timings in ms."""

    def camera_mismatch(self, P: np.ndarray, image_size: Tuple[int, int]) -> List[str]:
        """What about this camera the model was not trained for ([] when nothing)."""


def resolve_threshold(value: float, checkpoint_value: float) -> float:
    """The one rule for thresholds: negative = the checkpoint's own, else ``value``."""
    return float(checkpoint_value) if value < 0 else float(value)


def frame_decode(base: DecodeConfig, score_threshold: float, keypoint_threshold: float, max_detections: int,
                 classes: Sequence[str]) -> DecodeConfig:
    """The decode settings of one frame: the checkpoint's ``base`` with the settings' overrides."""
    return replace(base, center_threshold=resolve_threshold(score_threshold, base.center_threshold),
                   vertex_threshold=resolve_threshold(keypoint_threshold, base.vertex_threshold),
                   top_k=max(base.top_k, int(max_detections)), max_detections=int(max_detections),
                   classes=tuple(classes))


def build_detector(settings: PipelineSettings, checkpoint: Optional[Union[str, Path]] = None,
                   log: Any = None) -> Any:
    """The Detector the settings describe, configured (:meth:`DetectorInterface.configure`).

    ``checkpoint`` overrides ``settings.checkpoint`` (a caller that resolved "" to the installed demo
    model). ``log``: a callable given each line worth logging (runtime, far field, ground plane, a
    synthetic-only model's warning). Raises what Detector.from_file raises (CheckpointError,
    ExportError, PrecisionError, BackendError: one line each).
    """
    from rtm3d_core.inference.detector import Detector

    path = str(checkpoint if checkpoint is not None else settings.checkpoint)
    detector = Detector.from_file(path, backend=settings.backend, device=settings.device,
                                  precision=settings.precision, camera_normalization=settings.camera_normalization,
                                  max_input_size=tuple(settings.max_input_size))
    lines = [f"network {detector.backend_description}"
             + (f"; weights: {detector.origin}" if detector.origin else "")
             + f"; camera normalisation {detector.camera_normalization.value}, {detector.training_camera.describe()}"]
    lines += detector.configure(settings)
    if log is not None:
        for line in lines:
            log(line)
    return detector


def synthetic_only_warning(path: Union[str, Path], data_domain: str) -> Optional[str]:
    """The start-up warning for a model that has seen only synthetic scenes (None for any other)."""
    if data_domain != "synthetic":
        return None
    # The bundled model on the three real KITTI frames: none of the 4 objects found, about 13 false
    # boxes a frame (README, "The demo model").
    return (f"{path} was trained on synthetic scenes only: expect no useful boxes on real camera images; "
            f"see README 'Real weights' (e.g. -p checkpoint:=model_res18.pth, the authors' KITTI release)")
