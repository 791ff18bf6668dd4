"""Test doubles of the detector: each implements rtm3d_core.inference.pipeline.DetectorInterface, nothing more."""
from __future__ import annotations

from typing import Dict, List, Optional, Tuple

import numpy as np

from rtm3d_core.core.config import DecodeConfig, ModelConfig, RTM3DConfig
from rtm3d_core.core.detection import Detection
from rtm3d_core.solver.ground import GroundEstimate
from rtm3d_core.inference.settings import PipelineSettings


class StubDetector:
    """Returns fixed detections (filtered by ``decode`` as the real decoder does); records every call."""

    class_names = ("Car", "Pedestrian", "Cyclist")
    backend_description = "stub"
    precision_description = "fp32 (stub)"
    device_description = "cpu"

    def __init__(self, detections: Optional[List[Detection]] = None, fail: bool = False) -> None:
        self.detections = list(detections or [])
        self.fail = fail
        self.config = RTM3DConfig(model=ModelConfig(class_names=self.class_names))
        self.last_ground: Optional[GroundEstimate] = None
        self.calls: List[Tuple[Tuple[int, ...], np.ndarray]] = []
        self.decodes: List[DecodeConfig] = []
        self.configured: List[PipelineSettings] = []

    def configure(self, settings: PipelineSettings) -> List[str]:
        self.configured.append(settings)
        return []

    def camera_mismatch(self, P: np.ndarray, image_size: Tuple[int, int]) -> List[str]:
        return []

    def detect(self, image, P, decode: Optional[DecodeConfig] = None) -> Tuple[List[Detection], Dict[str, float]]:
        """Obeys ``decode`` as the real decoder does: score threshold, class filter, then the limit."""
        self.calls.append((image.shape, np.array(P)))
        if self.fail:
            raise RuntimeError("CUDA out of memory (simulated)\nsecond line")
        d = decode or self.config.decode
        self.decodes.append(d)
        out = [x for x in self.detections
               if x.score >= d.center_threshold and (not d.classes or x.class_name in d.classes)]
        return out[: d.max_detections], {"preprocess": 1.0, "network": 2.0, "decode": 3.0}


class WrappedDetector:
    """A real detector behind the interface, for doubles that change one behaviour (``detect``)."""

    def __init__(self, inner) -> None:
        self.inner = inner
        self.class_names = inner.class_names
        self.config = inner.config

    backend_description = property(lambda self: self.inner.backend_description)
    precision_description = property(lambda self: self.inner.precision_description)
    device_description = property(lambda self: self.inner.device_description)
    last_ground = property(lambda self: self.inner.last_ground)

    def configure(self, settings: PipelineSettings) -> List[str]:
        return self.inner.configure(settings)

    def camera_mismatch(self, P: np.ndarray, image_size: Tuple[int, int]) -> List[str]:
        return self.inner.camera_mismatch(P, image_size)

    def detect(self, image, P, decode: Optional[DecodeConfig] = None):
        return self.inner.detect(image, P, decode)


class TruthDetector(StubDetector):
    """The labelled objects of a drive as its detections (score 0.9, a fixed 4x4 covariance): a perfect
    detector for testing what comes after it (tracking). Which frame an image is comes from its pixels
    (the drive's image_02 PNGs, as rtm3d-make-bag puts them in a bag), so dropped or repeated frames
    are still answered right; an unknown image gets no detections (recorded in ``unknown``)."""

    def __init__(self, root, sequence: str = "0000") -> None:
        import hashlib
        from pathlib import Path

        import cv2

        from rtm3d_core.kitti import read_tracking_label

        super().__init__()
        self._digest = lambda image: hashlib.sha1(np.ascontiguousarray(image).tobytes()).hexdigest()
        training = Path(root) / "training"
        self.labels = read_tracking_label(training / "label_02" / f"{sequence}.txt")
        self.frame_of = {self._digest(cv2.imread(str(path), cv2.IMREAD_COLOR)): int(path.stem)
                         for path in sorted((training / "image_02" / sequence).glob("*.png"))}
        self.frames_seen: List[int] = []
        self.unknown = 0

    def detect(self, image, P, decode: Optional[DecodeConfig] = None):
        frame = self.frame_of.get(self._digest(image))
        if frame is None:
            self.unknown += 1
            self.detections = []
        else:
            self.frames_seen.append(frame)
            rows = self.labels.at_frame(frame)
            o = rows.objects[rows.track_id >= 0]
            cov = np.diag([0.2, 0.05, 0.5, 0.05]) ** 2
            self.detections = [Detection(str(o.type[i]), 0.9, o.bbox[i].copy(), o.location[i].copy(),
                                         o.dimensions[i].copy(), float(o.rotation_y[i]), float(o.alpha[i]),
                                         covariance=cov.copy()) for i in range(len(o))
                               if str(o.type[i]) in self.class_names]
        return super().detect(image, P, decode)
