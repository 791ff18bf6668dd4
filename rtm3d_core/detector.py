"""The Detector: image + P in, 3D boxes out (network -> decode -> solver).

    detector = Detector.from_checkpoint("model.pt", device="cpu")
    detections = detector(image_bgr, P)   # list of rtm3d_core.detection.Detection

Any image size is accepted (see preprocess.py); boxes come back in the caller's camera frame and
image pixels. Thresholds, limits and the class filter are per call (``detect(..., decode=DecodeConfig)``;
default: the checkpoint's), so a caller changing them from another thread never half-applies a change.
``precision`` (rtm3d_core.precision: auto | fp32 | bf16 | fp16) sets how the network
runs; ``auto`` is bf16 + channels_last on a CPU with native bf16 (AMX / AVX512-BF16). The network
step is a runner (rtm3d_core.backends): torch, or ONNX Runtime for an ``.onnx`` export
(``Detector.from_file("model.onnx")``); everything after it is the same code. Decoding and
the solver always work in fp32/fp64. Thresholds can be changed on a live detector (``score_threshold``,
``keypoint_threshold``), which the ROS node uses for run-time parameter updates.
"""
from __future__ import annotations

import os
import time
from dataclasses import replace
from typing import Dict, List, Optional, Sequence, Tuple, Union

import numpy as np
import torch

from .backends import NetworkRunner, OnnxRunner, TorchRunner, resolve_backend
from .checkpoint import load_checkpoint, resolve_device
from .config import DecodeConfig, RTM3DConfig
from .decode import decode_image
from .detection import Detection
from .encoding import IMAGE_MEAN, IMAGE_STD, DimensionStats
from .export import ExportError
from .precision import Precision, PrecisionError
from .preprocess import InputTransform, fit_to_input


class Detector:
    """A loaded RTM3D model with its decode and solver settings."""

    def __init__(self, model: Union[torch.nn.Module, NetworkRunner], config: RTM3DConfig, dim_stats: DimensionStats,
                 device: Union[str, torch.device] = "cpu", precision: Union[str, Precision] = "auto") -> None:
        """``model``: a torch network (run by a TorchRunner on ``device`` in ``precision``) or a ready
        runner (rtm3d_core.backends: TorchRunner, OnnxRunner), which then brings its own device."""
        if isinstance(model, torch.nn.Module):
            model = TorchRunner(model, resolve_device(device), precision)
        self.runner: NetworkRunner = model
        self.device = model.device
        self.config = config
        self.dim_stats = dim_stats
        self.class_names = tuple(config.model.class_names)
        self.input_size = tuple(config.model.input_size)
        # (x / 255 - mean) / std as one multiply-add per channel
        self._scale = 1.0 / (torch.tensor(IMAGE_STD, device=self.device) * 255.0)
        self._shift = -torch.tensor(IMAGE_MEAN, device=self.device) / torch.tensor(IMAGE_STD, device=self.device)
        self.last_timing: Dict[str, float] = {}

    @property
    def backend(self) -> str:
        """'torch' or 'onnxruntime'."""
        return self.runner.backend

    @property
    def backend_description(self) -> str:
        """One phrase for logs and diagnostics: 'torch bf16 channels_last (auto: ...)',
        'onnxruntime fp32 (CPUExecutionProvider, 2 threads)'."""
        return self.runner.describe()

    @property
    def precision(self) -> Precision:
        return self.runner.precision

    @property
    def model(self) -> Optional[torch.nn.Module]:
        """The torch network (None with ONNX Runtime)."""
        return getattr(self.runner, "model", None)

    @classmethod
    def from_checkpoint(cls, path, device: str = "cpu", precision: str = "auto") -> "Detector":
        """Raises checkpoint.CheckpointError (one line naming the file) on any bad file or device,
        precision.PrecisionError on a precision the device cannot run."""
        model, config, dim_stats, _ = load_checkpoint(path, device=device)
        return cls(model, config, dim_stats, device, precision)

    @classmethod
    def from_file(cls, path, backend: str = "auto", device: str = "cpu", precision: str = "auto",
                  providers: Optional[Sequence[str]] = None) -> "Detector":
        """A ``.pt`` checkpoint or an ``.onnx`` export (rtm3d-export) on ``backend``:

        * ``auto``: by the extension (``.onnx`` -> onnxruntime, else torch);
        * ``torch``: a ``.pt`` only, as ``from_checkpoint``;
        * ``onnxruntime``: an ``.onnx`` file, or a ``.pt`` checkpoint exported in memory first (a few
          seconds); the best execution provider installed (or ``providers``), fp32. ``device``
          ``cuda:N`` picks the GPU of the GPU providers.

        Errors, each one line naming the file: CheckpointError, export.ExportError (not an RTM3D
        export), backends.BackendError (unknown backend, ONNX Runtime cannot load it),
        PrecisionError (onnxruntime with bf16/fp16)."""
        kind = resolve_backend(backend, path)
        if kind == "torch":
            return cls.from_checkpoint(path, device=device, precision=precision)
        if str(precision).lower() not in ("auto", "fp32"):
            raise PrecisionError(f"backend onnxruntime runs the exported fp32 graph; precision {precision!r} is for "
                                 f"backend torch (TensorRT builds fp16 engines from the .onnx: see README)")
        from .export import export_checkpoint, parse_metadata

        where = os.fspath(path)
        if where.lower().endswith(".onnx"):
            if not os.path.isfile(where):
                raise ExportError(f"{where}: no such file")
            runner = OnnxRunner(where, device, providers)
        else:
            runner = OnnxRunner(export_checkpoint(where), device, providers, where=where)
        info = parse_metadata(runner.metadata, where)
        config = info.config
        if runner.input_size is not None and runner.input_size != tuple(config.model.input_size):
            # the graph is what runs: a fixed input shape decides the Detector's input size
            config = replace(config, model=replace(config.model, input_size=runner.input_size))
        return cls(runner, config, info.dim_stats)

    # ----------------------------------------------------------------- the checkpoint's defaults
    @property
    def score_threshold(self) -> float:
        """The default main-centre threshold (pass ``decode=`` to ``detect`` for another)."""
        return self.config.decode.center_threshold

    @property
    def keypoint_threshold(self) -> float:
        return self.config.decode.vertex_threshold

    def set_camera_height(self, height: float) -> str:
        """The camera's height above the road (metres) for the solver's ground-plane prior: > 0 uses it
        (with the checkpoint's measured spread, at least 5 cm), 0 keeps the checkpoint's (measured
        from its training labels), < 0 turns the prior off. A model trained on one rig and run on
        another needs this. Returns a phrase for logs."""
        s = self.config.solver
        if height < 0:
            self.config.solver = replace(s, ground_term=False)
            return "ground-plane prior off"
        if height > 0:
            self.config.solver = replace(s, ground_term=True, ground_height=float(height),
                                         ground_sigma=max(s.ground_sigma, 0.05))
        s = self.config.solver
        if s.energy != "calibrated" or not s.ground_term or s.ground_sigma <= 0:
            return "no ground-plane prior (uncalibrated checkpoint or paper energy)"
        return f"ground plane {s.ground_height:.2f} m below the camera (sigma {s.ground_sigma:.3f} m)"

    # ----------------------------------------------------------------- inference
    def preprocess(self, image_bgr: np.ndarray) -> Tuple[torch.Tensor, InputTransform]:
        """Network input [1, 3, H, W] (RGB, normalised) and the InputTransform used."""
        fitted, transform = fit_to_input(np.asarray(image_bgr), self.input_size)
        # HWC uint8 BGR -> HWC float RGB normalised in place; the NCHW view of it is channels_last,
        # which is what the bf16 path wants (the precision makes it contiguous for fp32).
        x = torch.from_numpy(fitted).to(self.device).flip(-1).float().mul_(self._scale).add_(self._shift)
        return self.precision.prepare_input(x.permute(2, 0, 1)[None]), transform

    @torch.inference_mode()
    def detect(self, image_bgr: np.ndarray, P: np.ndarray,
               decode: Optional[DecodeConfig] = None) -> Tuple[List[Detection], Dict[str, float]]:
        """(detections, timings in ms: preprocess, network, decode) for one image; ``decode`` (thresholds,
        top-K, max_detections, classes) replaces the checkpoint's decode settings for this call."""
        P = np.asarray(P, dtype=np.float64)
        if P.shape != (3, 4) or not np.isfinite(P).all():
            raise ValueError(f"P must be a finite 3x4 projection matrix, got shape {P.shape}")
        t0 = time.perf_counter()
        x, transform = self.preprocess(image_bgr)
        t1 = time.perf_counter()
        outputs = self.runner(x)
        t2 = time.perf_counter()
        dets = decode_image(outputs, P, transform, self.class_names, self.dim_stats,
                            decode if decode is not None else self.config.decode, self.config.solver)
        t3 = time.perf_counter()
        timing = {"preprocess": (t1 - t0) * 1e3, "network": (t2 - t1) * 1e3, "decode": (t3 - t2) * 1e3}
        self.last_timing = timing
        return dets, timing

    @torch.inference_mode()
    def warm_up(self) -> float:
        """One untimed forward on a blank input, so the first real frame does not pay for allocator
        and kernel set-up (several times a normal frame on CPU). Returns its milliseconds."""
        t0 = time.perf_counter()
        self.runner(torch.zeros(1, 3, self.input_size[1], self.input_size[0], device=self.device))
        return (time.perf_counter() - t0) * 1e3

    def __call__(self, image_bgr: np.ndarray, P: np.ndarray) -> List[Detection]:
        return self.detect(image_bgr, P)[0]
