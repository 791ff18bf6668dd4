"""The Detector: image + P in, 3D boxes out (network -> decode -> solver).

    detector = Detector.from_checkpoint("model.pt", device="cpu")
    detections = detector(image_bgr, P)   # list of rtm3d_core.core.detection.Detection

Any image size is accepted (see preprocess.py); boxes come back in the caller's camera frame and
image pixels. Thresholds, limits and the class filter are per call (``detect(..., decode=DecodeConfig)``;
default: the checkpoint's), so a caller changing them from another thread never half-applies a change.
``precision`` (rtm3d_core.core.precision: auto | fp32 | bf16 | fp16) sets how the network
runs; ``auto`` is bf16 + channels_last on a CPU with native bf16 (AMX / AVX512-BF16). The network
step is a runner (rtm3d_core.inference.backends): torch, or ONNX Runtime for an ``.onnx`` export
(``Detector.from_file("model.onnx")``); everything after it is the same code. Decoding and
the solver always work in fp32/fp64. The ROS node's run-time threshold updates are such per-call
``decode`` values (rtm3d_core.inference.pipeline.frame_decode); the detector itself keeps the checkpoint's.

``camera_normalization`` ('focal', default, 'focal_full' or 'off'; rtm3d_core.core.camera_normalization):
with 'focal' each image is resampled so its focal length in network pixels is the training camera's,
its principal point on the training camera's row and its rows cut or padded to the training camera's
(the width follows from the camera: a multiple of 32, at most ``max_input_size``), so a camera that
is not KITTI's still gets the right distances; 'focal_full' keeps every row (up to ``max_input_size``);
the training camera's own images are processed exactly as with 'off', which fits every image into
the checkpoint's input size.

``far_field`` (rtm3d_core.inference.far_field.FarFieldConfig, default on): a second network pass on the centre
of the view at twice the resolution, whose boxes replace or add to the first pass's beyond 25 m. The
solver estimates each image's ground plane from its objects (rtm3d_core.solver.ground) when the checkpoint's
calibration has the spreads it needs.

Per frame, a caller that keeps state across frames may pass ``context=FrameContext(ground=...,
far_field=...)`` (rtm3d_core.inference.frame_context): the ground plane's prior for this frame (a
GroundFilter's prediction: rtm3d_core.solver.ground_filter) and whether the far-field pass runs (a
FarFieldScheduler's decision: rtm3d_core.inference.far_field_schedule). Without one, every frame is
processed on its own, as before. A stream's loop::

    prior, view = detector.ground_prior(), detector.far_field_view((w, h), P)
    ground, scheduler = GroundFilter(prior), FarFieldScheduler(FarFieldSchedule("tracks"), detector.far_field)
    for k, (image, stamp, pose) in enumerate(frames):
        decision = scheduler.decide(k, predict_boxes(tracks, dt, P), view)
        dets, timing = detector.detect(image, P, context=FrameContext(ground.predict(stamp, pose), decision))
        ground.update(detector.last_ground)
        tracks = tracker.update(dets, stamp, pose, image=image, camera_matrix=P)
"""
from __future__ import annotations

import os
import time
from dataclasses import replace
from typing import Dict, List, Optional, Sequence, Tuple, Union

import cv2
import numpy as np
import torch

from rtm3d_core.inference.backends import NetworkRunner, OnnxRunner, TorchRunner, choose_backend
from rtm3d_core.core.camera_normalization import CameraNormalization, camera_mismatch
from rtm3d_core.deploy.checkpoint import CheckpointError, data_domain, describe_origin, load_checkpoint, resolve_device
from rtm3d_core.core.config import DecodeConfig, RTM3DConfig, SolverConfig
from rtm3d_core.inference.decode import decode_objects, solve_decoded, to_detections
from rtm3d_core.inference.far_field import (FarFieldConfig, FarFieldDecision, far_field_solver, far_field_transform,
                                            merge_far_field, needs_far_field, view_box)
from rtm3d_core.inference.frame_context import FrameContext
from rtm3d_core.solver.ground import GroundEstimate, GroundPrior
from rtm3d_core.solver.solve import warm_up_solver
from rtm3d_core.core.detection import Detection
from rtm3d_core.core.encoding import IMAGE_MEAN, IMAGE_STD, DimensionStats
from rtm3d_core.deploy.export import ExportError
from rtm3d_core.inference.exposure import ExposureReference, normalize_exposure
from rtm3d_core.core.precision import Precision, PrecisionError
from rtm3d_core.core.preprocess import (InputTransform, apply_transform, native_transform, normalized_transform,
                                       pad_colour)
from rtm3d_core.inference.settings import DEFAULT_MAX_INPUT_SIZE, PipelineSettings
from rtm3d_core.core.training_camera import TrainingCamera, TrainingCameraError, kitti_training_camera, training_camera


class NonFiniteOutputError(RuntimeError):
    """The network gave NaN or inf: its weights or its input are broken, and "nothing found" would be a lie."""


def check_finite_outputs(outputs: Dict[str, torch.Tensor]) -> None:
    """NonFiniteOutputError naming the first head whose output is not finite (a corrupt model runs and
    finds nothing; the frame must count as failed, not as an empty road). About 0.1 ms a frame."""
    for name, value in outputs.items():
        if not bool(torch.isfinite(value).all()):
            bad = int((~torch.isfinite(value)).sum())
            raise NonFiniteOutputError(f"network output {name} has {bad} non-finite value(s) of {value.numel()} "
                                       f"(corrupt weights or input)")


class Detector:
    """A loaded RTM3D model with its decode and solver settings."""

    def __init__(self, model: Union[torch.nn.Module, NetworkRunner], config: RTM3DConfig, dim_stats: DimensionStats,
                 device: Union[str, torch.device] = "cpu", precision: Union[str, Precision] = "auto",
                 camera_normalization: Union[str, CameraNormalization] = CameraNormalization.FOCAL,
                 max_input_size: Tuple[int, int] = DEFAULT_MAX_INPUT_SIZE,
                 training_camera: Optional[TrainingCamera] = None,
                 far_field: Optional[FarFieldConfig] = None, origin: str = "",
                 data_domain: str = "unknown", exposure_reference: Optional[ExposureReference] = None) -> None:
        """``model``: a torch network (run by a TorchRunner on ``device`` in ``precision``) or a ready
        runner (rtm3d_core.inference.backends: TorchRunner, OnnxRunner), which then brings its own device. A
        runner with a fixed input shape (an ONNX export without ``--dynamic``) keeps that shape under
        focal normalisation: the resampled image is cropped or padded to it. ``far_field``: the
        second, zoomed look at the far field (rtm3d_core.inference.far_field; default on, ``FarFieldConfig(zoom=0)``
        = off); an attribute that may be replaced between calls."""
        # where the weights come from and which data trained them (checkpoint.describe_origin; '' unknown)
        self.origin = origin
        # which data trained it: synthetic | kitti | custom | unknown (checkpoint.data_domain)
        self.data_domain = data_domain
        # The training images' brightness and contrast (rtm3d_core.inference.exposure; None: not recorded) and the
        # one in use (None: exposure normalisation off; configure() sets it from the settings).
        self.exposure_reference = exposure_reference
        self.exposure = exposure_reference
        self.far_field = far_field if far_field is not None else FarFieldConfig()
        self.camera_normalization = CameraNormalization.parse(camera_normalization)
        if len(max_input_size) != 2 or any(int(v) < 32 for v in max_input_size):
            raise ValueError(f"max_input_size must be (width, height), each at least 32, got {max_input_size}")
        self.max_input_size = (int(max_input_size[0]), int(max_input_size[1]))
        self.training_camera = training_camera or kitti_training_camera(config.model.input_size)
        self._transforms: Dict[Tuple, InputTransform] = {}
        self._fixed_input_size = None if isinstance(model, torch.nn.Module) else getattr(model, "input_size", None)
        if isinstance(model, torch.nn.Module):
            model = TorchRunner(model, resolve_device(device), precision)
        self.runner: NetworkRunner = model
        self.device = model.device
        self.config = config
        self._checkpoint_ground = {k: getattr(config.solver, k)
                                   for k in ("ground_term", "ground_height", "ground_sigma")}
        self.dim_stats = dim_stats
        self.class_names = tuple(config.model.class_names)
        self.input_size = tuple(config.model.input_size)
        # BGR -> RGB and (x / 255 - mean) / std as one 3x4 colour transform: row c picks the input
        # channel 2 - c, scales it and adds the shift. The authors' models (input_convention km3d)
        # were trained on cv2's BGR channels normalised with the RGB-ordered constants: channel c
        # is input channel c, with constant c (rtm3d_core.deploy.km3d).
        self.input_convention = config.model.input_convention
        self.head_layout = config.model.head_layout
        mean, std = np.asarray(IMAGE_MEAN, np.float64), np.asarray(IMAGE_STD, np.float64)
        self._normalise = np.zeros((3, 4), np.float32)
        source = [0, 1, 2] if self.input_convention == "km3d" else [2, 1, 0]
        self._normalise[[0, 1, 2], source] = 1.0 / (255.0 * std)
        self._normalise[:, 3] = -mean / std
        self._pad = pad_colour(self.input_convention)
        self.last_timing: Dict[str, float] = {}
        self.last_ground: Optional[GroundEstimate] = None
        # Why backend auto chose this runtime (Detector.from_file; '' when the caller chose)
        self.backend_choice = ""

    @property
    def backend(self) -> str:
        """'torch' or 'onnxruntime'."""
        return self.runner.backend

    @property
    def backend_description(self) -> str:
        """One phrase for logs and diagnostics: 'torch bf16 channels_last (auto: ...)',
        'onnxruntime fp32 (CPUExecutionProvider, 2 threads)'."""
        return self.runner.describe() + (f" [{self.backend_choice}]" if self.backend_choice else "")

    @property
    def precision(self) -> Precision:
        return self.runner.precision

    @property
    def precision_description(self) -> str:
        return self.precision.describe()

    @property
    def device_description(self) -> str:
        """'cpu', or 'cuda:0 (NVIDIA H100 80GB HBM3)': the node's /diagnostics hardware id."""
        if self.device.type != "cuda":
            return str(self.device)
        try:
            return f"{self.device} ({torch.cuda.get_device_name(self.device)})"
        except (RuntimeError, AssertionError):  # the name is cosmetic
            return str(self.device)

    @property
    def model(self) -> Optional[torch.nn.Module]:
        """The torch network (None with ONNX Runtime)."""
        return getattr(self.runner, "model", None)

    @classmethod
    def from_checkpoint(cls, path, device: str = "cpu", precision: str = "auto",
                        camera_normalization: Union[str, CameraNormalization] = CameraNormalization.FOCAL,
                        max_input_size: Tuple[int, int] = DEFAULT_MAX_INPUT_SIZE,
                        far_field: Optional[FarFieldConfig] = None) -> "Detector":
        """Raises checkpoint.CheckpointError (one line naming the file) on any bad file or device,
        precision.PrecisionError on a precision the device cannot run."""
        model, config, dim_stats, extra = load_checkpoint(path, device=device)
        try:
            camera = training_camera(extra, config.model.input_size)
        except TrainingCameraError as exc:
            raise CheckpointError(f"checkpoint {path}: {exc}") from None
        return cls(model, config, dim_stats, device, precision, camera_normalization, max_input_size, camera,
                   far_field, describe_origin(extra), data_domain(extra), ExposureReference.from_extra(extra))

    @classmethod
    def from_file(cls, path, backend: str = "auto", device: str = "cpu", precision: str = "auto",
                  providers: Optional[Sequence[str]] = None,
                  camera_normalization: Union[str, CameraNormalization] = CameraNormalization.FOCAL,
                  max_input_size: Tuple[int, int] = DEFAULT_MAX_INPUT_SIZE,
                  far_field: Optional[FarFieldConfig] = None) -> "Detector":
        """A ``.pt`` checkpoint or an ``.onnx`` export (rtm3d-export) on ``backend``:

        * ``auto``: by the extension (``.onnx`` -> onnxruntime, else torch);
        * ``torch``: a ``.pt`` only, as ``from_checkpoint``;
        * ``onnxruntime``: an ``.onnx`` file, or a ``.pt`` checkpoint exported in memory first (a few
          seconds); the best execution provider installed (or ``providers``), fp32. ``device``
          ``cuda:N`` picks the GPU of the GPU providers.

        Errors, each one line naming the file: CheckpointError, export.ExportError (not an RTM3D
        export), backends.BackendError (unknown backend, ONNX Runtime cannot load it),
        PrecisionError (onnxruntime with bf16/fp16)."""
        kind, why = choose_backend(backend, path, device, precision)
        options = dict(camera_normalization=camera_normalization, max_input_size=max_input_size, far_field=far_field)
        if kind == "torch":
            detector = cls.from_checkpoint(path, device=device, precision=precision, **options)
        elif str(precision).lower() not in ("auto", "fp32"):
            raise PrecisionError(f"backend onnxruntime runs the exported fp32 graph; precision {precision!r} is for "
                                 f"backend torch (TensorRT builds fp16 engines from the .onnx: see README)")
        else:
            runner = cls._onnx_runner(path, device, providers, fall_back=bool(why))
            if runner is None:  # auto promised the faster runtime, not a failure: torch runs it
                detector = cls.from_checkpoint(path, device=device, precision=precision, **options)
                why = "auto: torch, the ONNX export failed"
            else:
                detector = cls._from_onnx_runner(runner, os.fspath(path), **options)
        detector.backend_choice = why
        return detector

    @staticmethod
    def _onnx_runner(path, device: str, providers: Optional[Sequence[str]], fall_back: bool) -> Optional[OnnxRunner]:
        """An OnnxRunner of an .onnx file, or of a .pt exported in memory (any input size, as torch:
        focal normalisation and the far-field pass choose it per camera); None when that export
        fails and ``fall_back`` (else its ExportError)."""
        from rtm3d_core.deploy.export import check_onnx_weights, export_checkpoint

        where = os.fspath(path)
        if where.lower().endswith(".onnx"):
            if not os.path.isfile(where):
                raise ExportError(f"{where}: no such file")
            runner = OnnxRunner(where, device, providers)  # an unreadable file: ONNX Runtime's one line
            check_onnx_weights(where, where)
            return runner
        try:
            graph = export_checkpoint(where, dynamic=True)
        except ExportError:
            if not fall_back:
                raise
            return None
        return OnnxRunner(graph, device, providers, where=where)

    @classmethod
    def _from_onnx_runner(cls, runner: OnnxRunner, where: str, **options) -> "Detector":
        """The Detector of an ONNX graph: config, statistics and camera from its metadata."""
        from rtm3d_core.deploy.export import check_outputs, parse_metadata

        info = parse_metadata(runner.metadata, where)
        check_outputs(runner.output_names, runner.output_shapes, info.config, where)
        config = info.config
        if runner.input_size is not None and runner.input_size != tuple(config.model.input_size):
            # the graph is what runs: a fixed input shape decides the Detector's input size
            config = replace(config, model=replace(config.model, input_size=runner.input_size))
        extra = info.checkpoint.get("extra") or {}
        try:
            camera = training_camera(extra, config.model.input_size)
        except TrainingCameraError as exc:
            raise ExportError(f"{where}: {exc}") from None
        return cls(runner, config, info.dim_stats, training_camera=camera, origin=describe_origin(extra),
                   data_domain=data_domain(extra), exposure_reference=ExposureReference.from_extra(extra), **options)

    # ----------------------------------------------------------------- the camera
    def input_transform(self, image_size: Tuple[int, int], P: Optional[np.ndarray] = None) -> InputTransform:
        """How an image of ``image_size`` from the camera ``P`` becomes the network input: resampled
        to the training focal length (camera_normalization 'focal', with P), else fitted into the
        configured input size. Cached per camera."""
        if not self.camera_normalization.resamples or P is None:
            return native_transform(image_size, self.input_size, self.input_convention)
        P = np.asarray(P, dtype=np.float64)
        key = (tuple(image_size), float(P[0, 0]), float(P[0, 2]), float(P[1, 2]))
        t = self._transforms.get(key)
        if t is None:
            if len(self._transforms) > 16:  # a camera whose P changes every frame: do not grow forever
                self._transforms.clear()
            t = normalized_transform(image_size, key[1], key[2:], self.training_camera.fx, self.input_size,
                                     self.max_input_size, fixed_size=self._fixed_input_size,
                                     training_principal_row=float(np.mean(self.training_camera.cy_range)),
                                     training_principal_rows=tuple(self.training_camera.cy_range),
                                     full_height=self.camera_normalization is CameraNormalization.FOCAL_FULL,
                                     convention=self.input_convention)
            self._transforms[key] = t
        return t

    def camera_mismatch(self, P: np.ndarray, image_size: Tuple[int, int]) -> List[str]:
        """What about this camera the model was not trained for, given the normalisation in use
        ([] when nothing): the node warns about it once and reports it in /diagnostics."""
        return camera_mismatch(P, image_size, self.training_camera, self.camera_normalization, self.input_size,
                               self.input_convention)

    # ----------------------------------------------------------------- the checkpoint's defaults
    @property
    def score_threshold(self) -> float:
        """The default main-centre threshold (pass ``decode=`` to ``detect`` for another)."""
        return self.config.decode.center_threshold

    @property
    def keypoint_threshold(self) -> float:
        return self.config.decode.vertex_threshold

    def configure(self, settings: "PipelineSettings") -> List[str]:
        """The far-field pass and the ground plane of ``settings``; one log line each."""
        self.far_field = settings.far_field
        self.exposure = self.exposure_reference if settings.exposure_normalization else None
        return [self.far_field.describe(),
                self.exposure.describe() if self.exposure else "exposure normalisation off",
                self.set_camera_height(float(settings.camera_height), bool(settings.ground_per_image))]

    def set_camera_height(self, height: float, per_image: bool = True) -> str:
        """The camera's height above the road (metres) for the solver's ground-plane prior: > 0 uses it
        (with the checkpoint's measured spread, at least 5 cm), 0 keeps the checkpoint's (measured
        from its training labels), < 0 turns the prior off. A model trained on one rig and run on
        another needs this. ``per_image``: estimate each image's height from its objects around that
        prior (rtm3d_core.solver.ground; needs a checkpoint calibrated with the spreads), else the fixed
        plane. Returns a phrase for logs."""
        s = self.config.solver
        if height < 0:
            self.config.solver = replace(s, ground_term=False)
            return "ground-plane prior off"
        if height > 0:
            s = replace(s, ground_term=True, ground_height=float(height), ground_sigma=max(s.ground_sigma, 0.05))
        else:  # the checkpoint's plane again, whatever an earlier call set
            s = replace(s, **self._checkpoint_ground)
        self.config.solver = s = replace(s, ground_per_image=bool(per_image))
        if not s.uses_ground:
            return "no ground-plane prior (uncalibrated checkpoint or paper energy)"
        fixed = f"ground plane {s.ground_height:.2f} m below the camera (sigma {s.ground_sigma:.3f} m)"
        if s.ground_from_image:
            return (f"ground plane estimated in each image from its objects around {s.ground_height:.2f} m below "
                    f"the camera (sigma {s.ground_image_sigma:.3f} m between images, "
                    f"{s.ground_object_sigma:.3f} m for objects)")
        if per_image and s.ground_image_sigma <= 0:
            return fixed + "; no per-image estimate (the checkpoint's calibration predates it: rtm3d-calibrate)"
        return fixed

    def ground_prior(self) -> Optional[GroundPrior]:
        """The configured ground plane as a prior, where a GroundFilter starts and resets: the
        per-image estimate's prior (height, spread between images), else the fixed plane's; None
        when the solver has no ground term."""
        s = self.config.solver
        if not s.uses_ground:
            return None
        spread = s.ground_image_sigma if s.ground_from_image else s.ground_sigma
        return GroundPrior(float(s.ground_height), float(spread))

    def solver_for(self, ground: Optional[GroundPrior]) -> SolverConfig:
        """The solver settings of a frame whose ground prior is ``ground`` (None: the configured ones):
        the per-image estimate's prior, or the fixed plane (its spread the objects' own plus the
        prior's). Without a ground term there is nothing to replace."""
        s = self.config.solver
        if ground is None or not s.uses_ground:
            return s
        if s.ground_from_image:
            return replace(s, ground_height=float(ground.height), ground_image_sigma=float(ground.sigma))
        spread = float(np.hypot(s.ground_object_sigma, ground.sigma)) if s.ground_object_sigma > 0 else s.ground_sigma
        return replace(s, ground_height=float(ground.height), ground_sigma=spread)

    def far_field_view(self, image_size: Tuple[int, int], P: np.ndarray) -> Optional[np.ndarray]:
        """(x1, y1, x2, y2) in the image's pixels that the far-field pass sees for this camera (None
        when the pass is off): where a FarFieldScheduler looks for tracks."""
        if not self.far_field.enabled:
            return None
        P = np.asarray(P, dtype=np.float64)
        base = self.input_transform(tuple(image_size), P)
        return view_box(far_field_transform(base, P[:2, 2] / P[2, 2], self.far_field.zoom))

    # ----------------------------------------------------------------- inference
    def preprocess(self, image_bgr: np.ndarray, P: Optional[np.ndarray] = None,
                   transform: Optional[InputTransform] = None) -> Tuple[torch.Tensor, InputTransform]:
        """Network input [1, 3, H, W] (RGB, normalised) and the InputTransform used (``transform``, else
        ``input_transform``)."""
        image_bgr = np.asarray(image_bgr)
        if image_bgr.ndim != 3:
            raise ValueError(f"expected a uint8 HxWx3 BGR image, got {image_bgr.dtype} {image_bgr.shape}")
        if transform is None:
            transform = self.input_transform((image_bgr.shape[1], image_bgr.shape[0]), P)
        fitted = apply_transform(image_bgr, transform, self._pad)
        # HWC uint8 BGR -> HWC float RGB, normalised, in one OpenCV pass (0.17 ms at 640x192; torch's
        # flip + multiply + add took 0.5 ms, and 20 ms whenever another process held the cores, its
        # intra-op threads waiting for each other). The NCHW view of HWC is channels_last, which is
        # what the bf16 path wants (the precision makes it contiguous for fp32).
        rgb = cv2.transform(fitted.astype(np.float32), self._normalise)
        x = torch.from_numpy(rgb).to(self.device)
        return self.precision.prepare_input(x.permute(2, 0, 1)[None]), transform

    @torch.inference_mode()
    def detect(self, image_bgr: np.ndarray, P: np.ndarray, decode: Optional[DecodeConfig] = None,
               context: Optional[FrameContext] = None) -> Tuple[List[Detection], Dict[str, float]]:
        """(detections, timings in ms: preprocess, network, decode, each over both passes when the
        far-field pass ran, and far_field: the second pass's share of them, 0 when it did not run)
        for one image; ``decode`` (thresholds, top-K, max_detections, classes) replaces the
        checkpoint's decode settings for this call; ``context`` (FrameContext) carries this frame's
        ground prior and far-field decision (None: the configured prior, the pass when the first
        found a far candidate). The image's ground estimate (rtm3d_core.solver.ground) is
        ``last_ground`` afterwards: what a GroundFilter's ``update`` takes."""
        P = np.asarray(P, dtype=np.float64)
        if P.shape != (3, 4) or not np.isfinite(P).all():
            raise ValueError(f"P must be a finite 3x4 projection matrix, got shape {P.shape}")
        if context is not None and not isinstance(context, FrameContext):
            raise TypeError(f"context must be a FrameContext or None, got {type(context).__name__}")
        ctx = context if context is not None else FrameContext()
        dcfg = decode if decode is not None else self.config.decode
        scfg = self.solver_for(ctx.ground)
        t0 = time.perf_counter()
        image_bgr, gain = normalize_exposure(image_bgr, self.exposure)
        x, transform = self.preprocess(image_bgr, P)
        t1 = time.perf_counter()
        outputs = self.runner(x)
        check_finite_outputs(outputs)
        t2 = time.perf_counter()
        dets, ground = self.decode_outputs(outputs, P, transform, dcfg, scfg)
        t3 = time.perf_counter()
        timing = {"preprocess": (t1 - t0) * 1e3, "network": (t2 - t1) * 1e3, "decode": (t3 - t2) * 1e3,
                  "far_field": 0.0, "exposure_gain": gain}
        far = self.far_field
        if far.enabled and ctx.far_field is not FarFieldDecision.SKIP:
            zoomed = far_field_transform(transform, P[:2, 2] / P[2, 2], far.zoom)
            box = view_box(zoomed)
            if ctx.far_field is FarFieldDecision.RUN or needs_far_field(dets, box, far):
                dets = self._far_field_pass(image_bgr, P, zoomed, dets, (ground, scfg, dcfg), timing)
        self.last_timing = timing
        self.last_ground = ground
        return dets, timing

    def _far_field_pass(self, image_bgr: np.ndarray, P: np.ndarray, zoomed: InputTransform, near: List[Detection],
                        solve: Tuple[Optional[GroundEstimate], SolverConfig, DecodeConfig],
                        timing: Dict[str, float]) -> List[Detection]:
        """The second pass on the ``zoomed`` view merged into the first pass's ``near`` boxes, solved on
        the first pass's ground estimate (``solve``: it, the frame's solver and decode settings); its
        times are added to ``timing``."""
        ground, scfg, dcfg = solve
        t3 = time.perf_counter()
        x, _ = self.preprocess(image_bgr, P, zoomed)
        t4 = time.perf_counter()
        outputs = self.runner(x)
        check_finite_outputs(outputs)
        t5 = time.perf_counter()
        second, _ = self.decode_outputs(outputs, P, zoomed, dcfg, far_field_solver(scfg, ground),
                                        depth_scale=self.far_field.zoom)
        # Best first and at most max_detections, as one pass returns them.
        merged = merge_far_field(near, second, view_box(zoomed), self.far_field)
        dets = sorted(merged, key=lambda d: -d.score)[:dcfg.max_detections]
        t6 = time.perf_counter()
        timing["preprocess"] += (t4 - t3) * 1e3
        timing["network"] += (t5 - t4) * 1e3
        timing["decode"] += (t6 - t5) * 1e3
        timing["far_field"] = (t6 - t3) * 1e3
        return dets

    def decode_outputs(self, outputs, P: np.ndarray, transform: InputTransform, dcfg: DecodeConfig, scfg,
                       depth_scale: float = 1.0) -> Tuple[List[Detection], Optional[GroundEstimate]]:
        """Decode + solve one network pass's ``outputs`` (its input made with ``transform``):
        (detections, the image's ground estimate or None). ``depth_scale``: what the network's depth
        is multiplied by (a zoomed view makes everything look that much closer)."""
        objects = decode_objects(outputs, P, transform, self.dim_stats, dcfg, self.class_names, self.head_layout)
        if objects is None or len(objects) == 0:
            return [], None
        if depth_scale != 1.0 and objects.depth is not None:
            objects = replace(objects, depth=objects.depth * depth_scale)
        res = solve_decoded(objects, P, transform, scfg)
        return to_detections(objects, res, P, transform, self.class_names, dcfg), res.ground

    @torch.inference_mode()
    def warm_up(self, image_size: Optional[Tuple[int, int]] = None, P: Optional[np.ndarray] = None) -> float:
        """One untimed forward on a blank input of the size this camera's images get (the configured
        input size without one), so the first real frame does not pay for allocator and kernel set-up
        (several times a normal frame on CPU). Returns its milliseconds."""
        W, H = self.input_transform(image_size, P).input_size if image_size is not None else self.input_size
        t0 = time.perf_counter()
        self.runner(torch.zeros(1, 3, H, W, device=self.device))
        warm_up_solver()  # the compiled iterations: compiled once (seconds), then loaded from the cache
        return (time.perf_counter() - t0) * 1e3

    def __call__(self, image_bgr: np.ndarray, P: np.ndarray) -> List[Detection]:
        return self.detect(image_bgr, P)[0]
