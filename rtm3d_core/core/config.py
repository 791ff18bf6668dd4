"""The one configuration of the project, as plain dataclasses.

Read top-down: :class:`ModelConfig` (network), :class:`LossConfig` (paper loss weights),
:class:`TargetConfig` (training-target drawing), :class:`DecodeConfig` (heatmap decoding),
:class:`SolverConfig` (3D box fitting), :class:`TrainConfig` (optimiser and augmentation) and the
top :class:`RTM3DConfig` holding them all.

``RTM3DConfig.to_dict()`` gives nested plain python types (lists, not tuples) so a checkpoint can
store it and be loaded with ``torch.load(weights_only=True)``; ``RTM3DConfig.from_dict`` reverses
it. Unknown keys raise :class:`ConfigError` naming the section and the key (``strict=False`` logs a
warning and ignores them instead, e.g. to read a newer file with an older release). Missing keys
take their defaults, so files written before a field was added still load.
"""
from __future__ import annotations

import dataclasses
import logging
import math
import typing
from dataclasses import dataclass, field
from typing import Any, Dict, Tuple

logger = logging.getLogger(__name__)

BACKBONES = ("resnet18", "dla34")
# Network runtimes (rtm3d_core.inference.backends; node parameter ``backend``, ``--backend``): auto = by the
# model file's extension. Here, torch-free, so command lines and the node's parameter table can list them.
RUNTIME_BACKENDS = ("auto", "torch", "onnxruntime")
# Heads the paper (Table 5 / Sec. 3.1) calls optional; main_center, vertex_heatmap and
# vertex_coords are fundamental and always built.
OPTIONAL_HEADS = ("center_offset", "vertex_offset", "dimensions", "orientation", "depth")
FUNDAMENTAL_HEADS = ("main_center", "vertex_heatmap", "vertex_coords")
# The up-sampling path between backbone and heads (rtm3d_core.model.build_neck): "upsample" is the
# paper's (three bilinear x2 stages with 1x1 convs, strides 16/8/4 for KFPN); "deconv" the authors'
# released ResNet-18 (three 4x4 stride-2 transposed convolutions to 256 channels, stride 4 only);
# "dla_up" their released DLA-34 (DLA-up + IDA-up with modulated deformable convolutions, stride 4).
NECKS = ("upsample", "deconv", "dla_up")
# What the heads are and how their outputs are encoded: "rtm3d" ours (rtm3d_core.core.encoding); "km3d" the
# authors' KM3D / RTM3D++ release (rtm3d_core.deploy.km3d: hm, wh, hps, rot, dim, prob, reg, hm_hp, hp_offset).
HEAD_LAYOUTS = ("rtm3d", "km3d")
# How an image becomes the network input (rtm3d_core.core.preprocess): "rtm3d" ours (RGB, fitted at the
# top left, padded with the mean colour); "km3d" the authors' (their BGR channels normalised with the
# RGB-ordered ImageNet constants, the image centre on the input centre scaled by W / max(w, h), black
# border). Each is what the model's weights were trained on.
INPUT_CONVENTIONS = ("rtm3d", "km3d")
# The heads of the km3d layout under our names (rtm3d_core.deploy.km3d.OFFICIAL_HEADS maps the authors').
KM3D_HEADS = ("main_center", "vertex_heatmap", "vertex_coords", "center_offset", "vertex_offset",
              "dimensions", "orientation", "box_size", "box_score")


CONFIDENCE_BINS = 10  # SolverConfig.keypoint_sigma_by_confidence: bins of width 0.1 over [0, 1]


class ConfigError(ValueError):
    """A configuration value or a configuration file is invalid."""


@dataclass
class ModelConfig:
    """Network layout (paper Sec. 3.1)."""

    # resnet18 is the default because it is the paper's real-time variant and the one that runs
    # acceptably on CPU; dla34 is the paper's more accurate variant.
    backbone: str = "resnet18"
    # Width of the 3x3 conv in every head. CenterNet used 64 for ResNet and 256 for DLA; on CPU
    # it is a large part of the run time at 1280x384.
    head_width: int = 64
    class_names: Tuple[str, ...] = ("Car", "Pedestrian", "Cyclist")
    # Network input (width, height); the paper pads KITTI images to 1280x384. Multiples of 32.
    input_size: Tuple[int, int] = (1280, 384)
    use_kfpn: bool = True
    # Optional heads (paper Table 5); fundamental heads cannot be switched off.
    center_offset: bool = True
    vertex_offset: bool = True
    # One (dx, dy) offset map per keypoint channel (18 channels) instead of the paper's one shared
    # 2-channel map. Not the paper's: with one shared map, keypoints of different channels that fall
    # in the same output cell (30 % of them at 640x192) collide in training and each reads the
    # other's offset when snapped. False = the paper's head. Checkpoints written before this option
    # existed load as False.
    vertex_offset_per_keypoint: bool = True
    dimensions: bool = True
    orientation: bool = True
    depth: bool = True
    # NECKS, HEAD_LAYOUTS, INPUT_CONVENTIONS above; the defaults are ours, the other values describe
    # the authors' released KITTI networks (rtm3d-import, or their file loaded directly).
    neck: str = "upsample"
    head_layout: str = "rtm3d"
    input_convention: str = "rtm3d"

    def __post_init__(self) -> None:
        self.class_names = tuple(str(c) for c in self.class_names)
        self.input_size = tuple(int(v) for v in self.input_size)  # type: ignore[assignment]
        if self.backbone not in BACKBONES:
            raise ConfigError(f"model.backbone must be one of {BACKBONES}, got {self.backbone!r}")
        if self.head_width < 1:
            raise ConfigError(f"model.head_width must be positive, got {self.head_width}")
        if not self.class_names:
            raise ConfigError("model.class_names must name at least one class")
        if len(self.input_size) != 2 or any(v <= 0 or v % 32 for v in self.input_size):
            raise ConfigError(f"model.input_size must be (width, height), multiples of 32, got {self.input_size}")
        for name, choices in (("neck", NECKS), ("head_layout", HEAD_LAYOUTS), ("input_convention", INPUT_CONVENTIONS)):
            if getattr(self, name) not in choices:
                raise ConfigError(f"model.{name} must be one of {choices}, got {getattr(self, name)!r}")
        if self.neck != "upsample" and self.use_kfpn:
            raise ConfigError(f"model.neck {self.neck!r} gives one stride-4 map: KFPN needs the 'upsample' neck's "
                              f"three scales (set use_kfpn false)")
        if self.neck == "dla_up" and self.backbone != "dla34":
            raise ConfigError("model.neck 'dla_up' is DLA-34's up-path (backbone dla34)")
        if self.head_layout == "km3d" and self.depth:
            raise ConfigError("model.head_layout 'km3d' has no depth head (set depth false)")

    @property
    def num_classes(self) -> int:
        return len(self.class_names)

    def enabled_heads(self) -> Tuple[str, ...]:
        """Names of the heads the network builds, fundamental ones first."""
        if self.head_layout == "km3d":
            return KM3D_HEADS
        return FUNDAMENTAL_HEADS + tuple(h for h in OPTIONAL_HEADS if getattr(self, h))


@dataclass
class LossConfig:
    """Loss weights of the paper's multi-task loss (Sec. 3.1, 'Training')."""

    main_center: float = 1.0  # omega_main
    vertex_heatmap: float = 1.0  # omega_kpver
    vertex_coords: float = 1.0  # omega_ver
    dimensions: float = 1.0  # omega_dim
    orientation: float = 0.5  # omega_ori
    # omega_Z. The paper's 0.1 makes the depth head the least-trained one (L2 on log depth: a 12 %
    # error gives 0.0015 of a total near 2), yet depth dominates the 3D error budget (an oracle
    # depth alone lifts Car AP_BEV from 17 to 89 on synthetic frames); 1.0 is our default, 0.1 the
    # paper's.
    depth: float = 1.0
    center_offset: float = 0.5  # omega_off^m
    vertex_offset: float = 0.5  # omega_off^v
    focal_alpha: float = 2.0
    focal_beta: float = 4.0


@dataclass
class TargetConfig:
    """How training targets are drawn (see rtm3d_core.training.targets)."""

    sigma_min: float = 3.0
    sigma_max: float = 19.0
    # 2D box area range (input pixels^2) mapped linearly onto [sigma_min, sigma_max]. The paper
    # takes them from the training set; these defaults are roughly KITTI's range at 1280x384
    # (a ~10x10 px far pedestrian up to a ~600x375 px close car). Recompute with
    # rtm3d_core.training.targets.box_area_range for another data set.
    area_min: float = 100.0
    area_max: float = 225000.0
    max_objects: int = 64
    # Objects whose 3D centre is closer than this (camera z, metres) get no target.
    min_depth: float = 0.5


@dataclass
class DecodeConfig:
    """Heatmap decoding (paper Sec. 4.1, 'In the inference step')."""

    center_threshold: float = 0.4
    vertex_threshold: float = 0.1
    top_k: int = 100
    # Max-pool window of the peak extraction.
    pool_kernel: int = 3
    # A regressed keypoint is snapped to the nearest peak of its vertex-heatmap channel when that
    # peak is within snap_fraction of the larger side of the box its regressed keypoints span, and
    # always within snap_min_radius (output-map cells): CenterNet's multi-pose grouping rule.
    snap: bool = True
    snap_fraction: float = 0.3
    snap_min_radius: float = 2.0
    # Detections are returned best first, at most this many per image.
    max_detections: int = 100
    # Not in the paper: a detection's score is its main-centre score times exp(-sigma_z / this), with
    # sigma_z the solver's (calibrated) standard deviation of the box centre's depth in metres: KITTI's
    # AP ranks boxes by score, and a box the solver places precisely is more often right in 3D (the
    # uncertainty-aware score of GUPNet and MonoFlex). Thresholds still apply to the main-centre score.
    # 0 = the paper's score; why 2 m: the README's "our choices" (measured on the demo model).
    depth_score_scale: float = 2.0
    # Only these class names are decoded (their peaks alone compete for top_k and max_detections,
    # and no other class reaches the solver); empty = every class of the model.
    classes: Tuple[str, ...] = ()
    # A fitted box farther than this (camera z, metres) is dropped: keypoints collapsed to a point
    # are best fitted by a box at infinity, which is no detection.
    max_depth: float = 150.0

    def __post_init__(self) -> None:
        self.classes = tuple(str(c) for c in self.classes)
        if not (math.isfinite(float(self.depth_score_scale)) and self.depth_score_scale >= 0):
            raise ConfigError(f"decode.depth_score_scale must be >= 0 metres (0 = the paper's score), "
                              f"got {self.depth_score_scale}")


@dataclass
class SolverConfig:
    """3D box estimation by nonlinear least squares (paper Sec. 3.2), see rtm3d_core.solver.solve."""

    # "calibrated" (default): every residual divided by its measured standard deviation, plus a
    # log-depth prior; "paper": the paper's energy as written (softmax keypoint weights, omega_d =
    # omega_r = 1, no depth term). See rtm3d_core.solver.solve.
    energy: str = "calibrated"
    depth_term: bool = True  # calibrated energy only: the network's depth as a prior on log depth
    # Calibrated energy only, not in the paper: objects stand on the ground, a plane y = ground_height
    # (metres below the camera, the rectified frame's y) with spread ground_sigma, both measured from
    # the labels by rtm3d_core.training.calibrate. Pins the depth to the bottom keypoints' image rows, which a
    # pixel constrains far better than the depth head does (0 = unknown: no term).
    ground_term: bool = True
    ground_height: float = 0.0
    ground_sigma: float = 0.0
    # Class indices the ground term is not applied to, chosen by rtm3d_core.training.calibrate where it makes
    # the class's boxes worse on the validation split (a class whose bottom keypoints are too close
    # together to pin the depth; the demo model keeps it for every class).
    ground_skip_classes: Tuple[int, ...] = ()
    # With the ground term, not in the paper: each image's ground height estimated from its own
    # objects (rtm3d_core.solver.ground), the camera height moving by centimetres from frame to frame. The
    # prior is ground_height with spread ground_image_sigma between images; objects stand
    # ground_object_sigma around their image's ground (both from the labels); a box solved without
    # the ground term has its bottom ground_free_sigma (per class, from the validation split) around
    # it. All measured by rtm3d_core.training.calibrate (unknown: the fixed plane y = ground_height).
    ground_per_image: bool = True
    ground_image_sigma: float = 0.0
    ground_object_sigma: float = 0.0
    ground_free_sigma: Tuple[float, ...] = ()
    dimension_weight: float = 1.0  # the paper's omega_d (paper energy)
    rotation_weight: float = 1.0  # the paper's omega_r (paper energy)
    # Standard deviations of the calibrated energy, per class in ModelConfig.class_names order,
    # measured on validation data by rtm3d_core.training.calibrate (stored in the checkpoint). Empty = the
    # uncalibrated defaults below. keypoint_sigma is in NETWORK-INPUT pixels (the decoder rescales
    # it to the caller's image); dimension_sigma holds (h, w, l) per class, flattened.
    keypoint_sigma: Tuple[float, ...] = ()
    # sigma of the 8 vertex keypoints as a function of their heatmap confidence, pooled over classes:
    # one value per confidence bin [0, 0.1), [0.1, 0.2), ..., [0.9, 1]. Measured, a keypoint at
    # confidence 0.2 is ~10x less accurate than one at 0.7, where the paper's softmax weights differ
    # by only 1.6x in sigma. Empty = keypoint_sigma (per class) for every keypoint, shaped by the
    # paper's softmax. With it, keypoint_sigma is keypoint 8's (its confidence is the centre score).
    keypoint_sigma_by_confidence: Tuple[float, ...] = ()
    dimension_sigma: Tuple[float, ...] = ()
    yaw_sigma: Tuple[float, ...] = ()
    log_depth_sigma: Tuple[float, ...] = ()
    default_keypoint_sigma: float = 2.0
    default_dimension_sigma: Tuple[float, ...] = (0.1, 0.1, 0.2)
    default_yaw_sigma: float = 0.2
    default_log_depth_sigma: float = 0.1
    # Per class: the factor on the solver's pose sigmas (covariance x factor^2) that makes them match
    # the errors measured on validation data (rtm3d_core.training.calibrate): network errors are correlated
    # and heavy-tailed where the energy assumes independent Gaussians. Empty = 1 (the energy's own).
    covariance_scale: Tuple[float, ...] = ()
    calibration: str = ""  # where the sigmas were measured (empty: not calibrated)

    def __post_init__(self) -> None:
        for name in ("keypoint_sigma", "keypoint_sigma_by_confidence", "dimension_sigma", "yaw_sigma",
                     "log_depth_sigma", "default_dimension_sigma", "covariance_scale", "ground_free_sigma"):
            setattr(self, name, tuple(float(v) for v in getattr(self, name)))
        if self.energy not in ("calibrated", "paper"):
            raise ConfigError(f"solver.energy must be 'calibrated' or 'paper', got {self.energy!r}")
        if self.keypoint_sigma_by_confidence and len(self.keypoint_sigma_by_confidence) != CONFIDENCE_BINS:
            raise ConfigError(f"solver.keypoint_sigma_by_confidence needs {CONFIDENCE_BINS} values "
                              "(one per 0.1 of confidence)")
        if len(self.default_dimension_sigma) != 3:
            raise ConfigError("solver.default_dimension_sigma must hold (h, w, l)")
        if any(not v > 0 for v in self.covariance_scale):
            raise ConfigError(f"solver.covariance_scale must be > 0, got {self.covariance_scale}")
        try:
            self.ground_skip_classes = tuple(sorted({int(v) for v in self.ground_skip_classes}))
        except (TypeError, ValueError):
            raise ConfigError("solver.ground_skip_classes must be class indices, "
                              f"got {self.ground_skip_classes!r}") from None
        if any(v < 0 for v in self.ground_skip_classes):
            raise ConfigError(f"solver.ground_skip_classes must be class indices >= 0, got {self.ground_skip_classes}")
        if any(not v > 0 for v in self.ground_free_sigma):
            raise ConfigError(f"solver.ground_free_sigma must be > 0, got {self.ground_free_sigma}")
        for name in ("ground_sigma", "ground_image_sigma", "ground_object_sigma"):
            if not (math.isfinite(float(getattr(self, name))) and getattr(self, name) >= 0):
                raise ConfigError(f"solver.{name} must be >= 0 metres, got {getattr(self, name)}")

    @property
    def uses_ground(self) -> bool:
        """Whether the energy has the ground term (calibrated, switched on, a measured plane)."""
        return self.energy == "calibrated" and self.ground_term and self.ground_sigma > 0

    @property
    def ground_from_image(self) -> bool:
        """Whether each image's ground height is estimated from its objects (rtm3d_core.solver.ground)."""
        return (self.uses_ground and self.ground_per_image and self.ground_image_sigma > 0
                and self.ground_object_sigma > 0 and bool(self.ground_free_sigma) and self.max_iterations > 0)

    # Real detections converge in 4-11 LM iterations from the network's priors (measured on the demo
    # model); the cap only bounds the time spent on junk peaks at low score thresholds.
    max_iterations: int = 15
    # Converged when the relative energy decrease (or Gauss-Newton's predicted one) is below this.
    tolerance: float = 1e-9
    initial_damping: float = 1e-4


@dataclass
class TrainConfig:
    """Optimiser and augmentation (paper Sec. 4.1)."""

    learning_rate: float = 2e-4
    epochs: int = 300
    lr_steps: Tuple[int, ...] = (150, 180)
    lr_gamma: float = 0.1
    batch_size: int = 16
    flip: bool = True
    flip_probability: float = 0.5
    # The paper also trains on the right image (labels projected with P3).
    right_image: bool = True
    right_image_probability: float = 0.5
    # Random scale/shift (not in the paper; off by default).
    random_affine: bool = False
    scale_range: float = 0.2
    shift_range: float = 0.1
    # Photometric corruptions (not in the paper; issue 22): with this probability a training image gets
    # one of exposure (x 0.3-1.7), contrast (x 0.4-1.2), sensor noise, motion blur or defocus, JPEG, fog
    # (rtm3d_core.training.augment.photometric); and with blank_probability it shows nothing to detect (darkened
    # to <= 8 %, black, or partly covered), its labels dropped where nothing is visible, so the network
    # learns that such frames hold no objects. 0 = off (the shipped demo model was trained without).
    photometric_probability: float = 0.0
    blank_probability: float = 0.0
    # Padding bands (not in the paper; issue 22): with this probability the rows above or below a random
    # row are the padding colour (rtm3d_core.training.augment.band), which is what focal normalisation gives a
    # camera whose principal point is on another row. 0 = off.
    band_probability: float = 0.0
    num_workers: int = 2
    seed: int = 0

    def __post_init__(self) -> None:
        self.lr_steps = tuple(int(s) for s in self.lr_steps)


@dataclass
class RTM3DConfig:
    model: ModelConfig = field(default_factory=ModelConfig)
    loss: LossConfig = field(default_factory=LossConfig)
    target: TargetConfig = field(default_factory=TargetConfig)
    decode: DecodeConfig = field(default_factory=DecodeConfig)
    solver: SolverConfig = field(default_factory=SolverConfig)
    train: TrainConfig = field(default_factory=TrainConfig)

    def to_dict(self) -> Dict[str, Any]:
        return _to_plain(self)

    @classmethod
    def from_dict(cls, data: Dict[str, Any], strict: bool = True) -> "RTM3DConfig":
        return _from_plain(cls, data, "config", strict)


def _to_plain(obj: Any) -> Any:
    if dataclasses.is_dataclass(obj):
        return {f.name: _to_plain(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, (tuple, list)):
        return [_to_plain(v) for v in obj]
    return obj


def _from_plain(cls: type, data: Any, where: str, strict: bool) -> Any:
    if isinstance(data, cls):
        return data
    if not isinstance(data, dict):
        raise ConfigError(f"{where}: expected a mapping, got {type(data).__name__}")
    hints = typing.get_type_hints(cls)
    known = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - known)
    if unknown:
        msg = f"{where}: unknown key(s) {', '.join(map(repr, unknown))} (known: {', '.join(sorted(known))})"
        if strict:
            raise ConfigError(msg)
        logger.warning("%s; ignored", msg)
    kwargs = {}
    for name in known & set(data):
        value, hint = data[name], hints[name]
        if dataclasses.is_dataclass(hint):
            value = _from_plain(hint, value, f"{where}.{name}", strict)
        elif typing.get_origin(hint) is tuple:
            if not isinstance(value, (list, tuple)):
                raise ConfigError(f"{where}.{name}: expected a list, got {value!r}")
            value = tuple(value)
        kwargs[name] = value
    try:
        return cls(**kwargs)
    except ConfigError as exc:
        raise ConfigError(f"{where}: {exc}") from None
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"{where}: {exc}") from None
