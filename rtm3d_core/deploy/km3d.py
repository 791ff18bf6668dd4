"""The authors' released KITTI networks (KM3D / "RTM3D++", github.com/Banconxuan/RTM3D, MIT licence):
their checkpoint files, and what each of their heads means, so our decode and the paper's solver run
on their weights.

Their files are ``torch.save({'epoch': int, 'state_dict': {...}[, 'optimizer': {...}]})`` of their
``PoseResNet`` (``--arch res_18``) or ``DLASeg`` (``--arch dla_34``), keys with ``module.`` when saved
from DataParallel (src/lib/models/model.py, save_model / load_model). ``read_checkpoint`` recognises
such a file by its keys and converts it in memory (:func:`convert_checkpoint`); ``rtm3d-import``
writes the converted checkpoint to disk. Everything below was read from their source; our code is
written from that reading, none of theirs is copied.

Decisions, each with the file of theirs it comes from:

* **Architecture** (src/lib/models/networks/msra_resnet.py, pose_dla_dcn.py, src/lib/opts.py):
  res_18 = the ResNet-18 trunk, three 4x4 stride-2 transposed convolutions to 256 channels
  (``neck: deconv``); dla_34 = the DLA-34 trunk with DLA-up + IDA-up over modulated deformable
  convolutions (``neck: dla_up``). Per head a 3x3 conv of ``head_conv`` channels (64 for ResNet,
  256 for DLA: opts.py), ReLU, 1x1 conv. Heads (opts.py, update_dataset_info_and_set_heads): hm 3,
  wh 2, hps 18, rot 8, dim 3, prob 1, reg 2, hm_hp 9, hp_offset 2 (:data:`OFFICIAL_HEADS` gives our
  names). No depth head.
* **Input** (src/lib/detectors/base_detector.py, pre_process with fix_res; src/lib/utils/image.py,
  get_affine_transform; opts.py, the KM3D dataset info): the image read by cv2 (BGR) is warped by
  s = 1280 / max(w, h) with its centre on the centre of the 1280x384 input (bilinear, black
  border), then (x / 255 - mean) / std with mean (0.485, 0.456, 0.406) and std (0.229, 0.224,
  0.225) applied to the channels in cv2's order, i.e. the RGB-ordered ImageNet constants on B, G, R
  (``input_convention: km3d``: preprocess.centered_transform, the Detector's colour transform).
* **Classes** (src/tools/kitti.py: cat_ids Car 1, Pedestrian 2, Cyclist 3; category_id - 1 in
  src/lib/datasets/sample/car_pose.py): hm channel 0 Car, 1 Pedestrian, 2 Cyclist.
* **Output coordinates** (car_pose.py): trans_output is the input warp scaled by 1/4, so a map
  position u_out is input pixel 4 u_out (no half-pixel shift; ours is 4 (u_out + 0.5) - 0.5).
* **hm, hm_hp**: sigmoid heatmaps (src/lib/detectors/car_pose.py, process); main-centre peak at
  the integer cell of the 2D box centre (car_pose.py: ct_int = int(ct)).
* **hps** (car_pose.py: kps = pts - ct_int; src/lib/models/decode.py, car_pose_decode(_faster)):
  18 numbers, (dx, dy) of the 9 keypoints from the main-centre cell's integer coordinates, in
  output cells; keypoints 0-3 the bottom corners, 4-7 the top ones, 8 the 3D centre, in the order
  of src/lib/utils/ddd_utils.py compute_box_3d, which is ours (geometry.KEYPOINT_UNIT).
* **reg** (car_pose.py: reg = ct - ct_int): the 2D box centre's sub-cell offset; their decode adds
  it to the box centre only, never to the keypoints, and so do we.
* **hp_offset** (car_pose.py: pts - pt_int): one (dx, dy) map shared by the 9 keypoint channels
  (``vertex_offset_per_keypoint: false``).
* **wh** (car_pose.py: wh = (w, h) of the 2D box in output cells): not used by our decode.
* **dim** (car_pose.py: dim = ann['dim'], the log-encoding commented out; decode.py gen_position reads
  h, w, l = dim[0], dim[1], dim[2]): (h, w, l) in metres, raw.
* **rot** (car_pose.py, rotbin/rotres: bin 1 for alpha < pi/6 or > 5pi/6 with residual alpha + pi/2,
  bin 2 for alpha > -pi/6 or < -5pi/6 with residual alpha - pi/2; decode.py gen_position): the
  observation angle alpha from [bin-1 logits (2), sin, cos, bin-2 logits (2), sin, cos]: bin 1 when
  rot[1] > rot[5] (each bin's second logit, not a softmax margin), then alpha = atan(rot[2] / rot[3])
  - pi/2, else atan(rot[6] / rot[7]) + pi/2 (``atan`` of the ratio, not atan2: a residual whose cosine
  is negative comes back pi away, as in their decode); rotation_y = alpha + atan2(u_8 - cx, fx) with
  u_8 keypoint 8's image column and fx, cx of P2, wrapped to [-pi, pi].
* **prob** (src/lib/models/losses.py, Position_loss: binary cross-entropy of prob against the 3D IoU
  of their geometric module's box with the label): the logit of the box's expected 3D IoU. Their
  KITTI output's score is hm x sigmoid(prob) (src/lib/utils/debugger.py, save_kitti_format with
  ``faster``); ours is the same (``Detection.score``; ``center_score`` keeps the heatmap's), and the
  thresholds apply to the heatmap score as for our models.
* **Training camera**: KITTI's, through their fit: :func:`km3d_training_camera`. Their fit scales
  each image by its own width, so KITTI's days (1224-1242 px wide, fx 707-722 px) all reach about
  741.5 px at the input (within 0.3 %), the principal point's row between 177 and 187: every KITTI
  frame gets exactly their transform under focal normalisation.

Their KITTI results come from their geometric module (an SVD fit without priors, decode.py
gen_position); ours from the paper's solver (rtm3d_core.solver.solve), which their code never shipped.
"""
from __future__ import annotations

import math
import os
from typing import Any, Dict, Mapping, Optional, Sequence, Tuple

import numpy as np
import torch

from rtm3d_core.deploy.checkpoint import CHECKPOINT_VERSION, FORMAT
from rtm3d_core.core.config import DecodeConfig, ModelConfig, RTM3DConfig, SolverConfig
from rtm3d_core.core.encoding import MIN_DIMENSION, DimensionStats

__all__ = ["OFFICIAL_HEADS", "ARCHS", "KITTI_CLASSES", "KM3DFormatError", "official_state_dict", "detect_arch",
           "km3d_config", "km3d_training_camera", "convert_state_dict", "to_official_state_dict",
           "convert_checkpoint", "save_official", "output_to_input_coords", "decode_alpha", "decode_dimensions",
           "box_score", "rotation_y"]

#: The authors' head names -> ours (rtm3d_core.model.rtm3d_net).
OFFICIAL_HEADS = {"hm": "main_center", "wh": "box_size", "hps": "vertex_coords", "rot": "orientation",
                  "dim": "dimensions", "prob": "box_score", "reg": "center_offset", "hm_hp": "vertex_heatmap",
                  "hp_offset": "vertex_offset"}
#: --arch -> (our backbone, our neck, their default head_conv).
ARCHS: Dict[str, Tuple[str, str, int]] = {"res_18": ("resnet18", "deconv", 64), "dla_34": ("dla34", "dla_up", 256)}
KITTI_CLASSES = ("Car", "Pedestrian", "Cyclist")
INPUT_SIZE = (1280, 384)  # their KITTI default_resolution [384, 1280] (opts.py)
OUTPUT_STRIDE = 4
DATA_DOMAIN = "kitti"
# Not measured (no labelled KITTI here): the spread of object bottoms around the 1.65 m plane on
# KITTI's roads (slopes, far objects), a weak prior until rtm3d-calibrate measures it on a val split.
DEFAULT_GROUND_SIGMA = 0.3
_CAMERA_HEIGHT = 1.65
# Their modules' prefixes -> ours.
_PREFIXES = {"res_18": (("deconv_layers.", "neck.deconv_layers."),),
             "dla_34": (("base.", "backbone."), ("dla_up.", "neck.dla_up."), ("ida_up.", "neck.ida_up."))}
_RESNET_TRUNK = ("conv1.", "bn1.", "layer1.", "layer2.", "layer3.", "layer4.")
_DROPPED = ("base.fc.",)  # DLA's ImageNet classifier, saved with their model but never run


class KM3DFormatError(ValueError):
    """An official-format file that cannot be used; one line naming the file and the problem."""


# --------------------------------------------------------------------------- recognising the file
def official_state_dict(data: Any) -> Optional[Dict[str, torch.Tensor]]:
    """The authors' state_dict (``module.`` removed) when ``data`` is one of their checkpoints (or a
    bare state_dict of theirs), recognised by its head keys; None for anything else."""
    if not isinstance(data, Mapping) or "format" in data:
        return None
    state = data.get("state_dict", data)
    if not isinstance(state, Mapping) or not state:
        return None
    keys = [k[len("module."):] if isinstance(k, str) and k.startswith("module.") else k for k in state]
    if not all(isinstance(k, str) for k in keys) or not any(k.startswith("hm.") for k in keys) \
            or not any(k.startswith("hps.") for k in keys):
        return None
    return {k: v for k, v in zip(keys, state.values())}


def detect_arch(state: Mapping[str, torch.Tensor], where: str) -> str:
    """'res_18' or 'dla_34' from the keys of an official state_dict; KM3DFormatError otherwise."""
    if any(k.startswith("deconv_layers.") for k in state):
        if any(".conv_offset_mask." in k for k in state if k.startswith("deconv_layers.")):
            raise KM3DFormatError(f"{where}: a 'resdcn' network (deformable deconvolutions): only the released "
                                  f"res_18 and dla_34 are supported")
        if "layer1.2.conv1.weight" in state or "layer1.0.conv3.weight" in state:
            raise KM3DFormatError(f"{where}: a deeper ResNet than 18 (layer1 has more than 2 basic blocks): only the "
                                  f"released res_18 and dla_34 are supported")
        return "res_18"
    if any(k.startswith("base.") for k in state) and any(k.startswith("dla_up.") for k in state):
        return "dla_34"
    raise KM3DFormatError(f"{where}: official-format keys (hm.*, hps.*) but neither a res_18 (deconv_layers.*) nor "
                          f"a dla_34 (base.*, dla_up.*) network")


# --------------------------------------------------------------------------- our description of it
def km3d_config(arch: str, class_names: Sequence[str] = KITTI_CLASSES, head_conv: Optional[int] = None) -> RTM3DConfig:
    """Our config of the authors' ``arch`` network: their heads, neck and input; the paper's decode
    thresholds; their score (no depth-aware score: their prob is the box's quality); the solver's
    calibrated energy with default sigmas (no depth term: no depth head) and KITTI's ground plane,
    until rtm3d-calibrate measures them."""
    if arch not in ARCHS:
        raise KM3DFormatError(f"unknown arch {arch!r} (expected one of {', '.join(ARCHS)})")
    backbone, neck, width = ARCHS[arch]
    model = ModelConfig(backbone=backbone, head_width=int(head_conv or width), class_names=tuple(class_names),
                        input_size=INPUT_SIZE, use_kfpn=False, vertex_offset_per_keypoint=False, depth=False,
                        neck=neck, head_layout="km3d", input_convention="km3d")
    return RTM3DConfig(model=model, decode=DecodeConfig(depth_score_scale=0.0),
                       solver=SolverConfig(ground_height=_CAMERA_HEIGHT, ground_sigma=DEFAULT_GROUND_SIGMA))


# KITTI's left colour camera (P2) on two of its recording days, with the image size it has there: the
# calibrations of the KITTI frames these machines hold (../shared/kitti_sample, and the authors' demo
# frames). KITTI object's training images come from five days whose focal lengths lie between these.
_KITTI_CAMERAS = (
    ((1242, 375), ((721.5377, 0.0, 609.5593, 44.85728), (0.0, 721.5377, 172.854, 0.2163791),
                   (0.0, 0.0, 1.0, 0.002745884))),
    ((1224, 370), ((707.0493, 0.0, 604.0814, 45.75831), (0.0, 707.0493, 180.5066, -0.3454157),
                   (0.0, 0.0, 1.0, 0.004981016))),
)


def km3d_training_camera(input_size: Sequence[int] = INPUT_SIZE):
    """KITTI's camera through the authors' centred fit: what their network saw in training (741.5 px
    focal length at 1280x384, 739.4-743.6 over KITTI's days: each image is scaled by its own width), the
    principal point's range over those days, 1.65 m above the road."""
    from rtm3d_core.core.preprocess import centered_transform
    from rtm3d_core.core.training_camera import TrainingCamera

    size = (int(input_size[0]), int(input_size[1]))
    P = np.array([centered_transform(image, size).projection_to_input(np.array(P2)) for image, P2 in _KITTI_CAMERAS])
    fx, fy, cx, cy = P[:, 0, 0], P[:, 1, 1], P[:, 0, 2], P[:, 1, 2]
    return TrainingCamera(size, float(np.median(fx)), float(np.median(fy)), (float(cx.min()), float(cx.max())),
                          (float(cy.min()), float(cy.max())), _CAMERA_HEIGHT, 0,
                          "KITTI's camera through the authors' centred fit (their KM3D release; KITTI's 2011_09_26 "
                          "and 2011_09_28 calibrations)")


# --------------------------------------------------------------------------- keys
def _our_key(key: str, arch: str) -> Optional[str]:
    """Our name of the authors' ``key`` (None: not part of the network)."""
    head, _, rest = key.partition(".")
    if head in OFFICIAL_HEADS:
        layer, _, param = rest.partition(".")
        if layer in ("0", "2") and param:
            return f"heads.{OFFICIAL_HEADS[head]}.{'conv' if layer == '0' else 'out'}.{param}"
        return None
    if arch == "res_18" and key.startswith(_RESNET_TRUNK):
        return "backbone." + key
    for theirs, ours in _PREFIXES[arch]:
        if key.startswith(theirs):
            return ours + key[len(theirs):]
    return None


def _their_key(key: str, arch: str) -> str:
    if key.startswith("heads."):
        _, name, layer, param = key.split(".", 3)
        official = {v: k for k, v in OFFICIAL_HEADS.items()}[name]
        return f"{official}.{'0' if layer == 'conv' else '2'}.{param}"
    if arch == "res_18" and key.startswith("backbone."):
        return key[len("backbone."):]
    for theirs, ours in _PREFIXES[arch]:
        if key.startswith(ours):
            return theirs + key[len(ours):]
    raise KeyError(key)


def convert_state_dict(state: Mapping[str, torch.Tensor], arch: str, own: Mapping[str, torch.Tensor],
                       where: str) -> Dict[str, torch.Tensor]:
    """The authors' ``state`` under our keys, checked against ``own`` (our network's state_dict):
    KM3DFormatError naming the file, the key and both shapes on the first tensor that does not fit,
    or the first key our network lacks or theirs lacks. Buffers a file of torch < 0.4.1 lacks
    (``num_batches_tracked``) are zero."""
    out: Dict[str, torch.Tensor] = {}
    for key, value in state.items():
        if key.startswith(_DROPPED):
            continue
        ours = _our_key(key, arch)
        if ours is None or ours not in own:
            raise KM3DFormatError(f"{where}: key {key} is not part of the {arch} KM3D network")
        if not isinstance(value, torch.Tensor):
            raise KM3DFormatError(f"{where}: key {key} holds a {type(value).__name__}, not a tensor")
        if tuple(value.shape) != tuple(own[ours].shape):
            raise KM3DFormatError(f"{where}: key {key} has shape {tuple(value.shape)}, the {arch} KM3D network needs "
                                  f"{tuple(own[ours].shape)}")
        out[ours] = value.detach().cpu().float() if value.is_floating_point() else value.detach().cpu()
    for key, value in own.items():
        if key not in out:
            if key.endswith("num_batches_tracked"):
                out[key] = torch.zeros_like(value)
            else:
                raise KM3DFormatError(f"{where}: key {_their_key(key, arch)} is missing (the {arch} KM3D network needs "
                                      f"shape {tuple(value.shape)})")
    return out


def to_official_state_dict(state: Mapping[str, torch.Tensor], arch: str) -> Dict[str, torch.Tensor]:
    """Our km3d-layout network's state_dict under the authors' keys (the inverse of convert_state_dict)."""
    return {_their_key(k, arch): v for k, v in state.items()}


def save_official(path: str, model: torch.nn.Module, arch: str, epoch: int = 0, data_parallel: bool = False) -> None:
    """Write ``model`` (our km3d layout) as the authors' training script saves theirs: what tests and
    benchmarks make official-format files with, and a way to hand weights back to their code."""
    state = to_official_state_dict(model.state_dict(), arch)
    if data_parallel:
        state = {"module." + k: v for k, v in state.items()}
    torch.save({"epoch": int(epoch), "state_dict": state}, path)


def convert_checkpoint(data: Mapping[str, Any], where: str, arch: Optional[str] = None,
                       class_names: Optional[Sequence[str]] = None) -> Dict[str, Any]:
    """Our checkpoint dict (checkpoint.read_checkpoint's layout) of the authors' file ``data``:
    config, classes, training camera, data domain and provenance recorded. ``arch`` (res_18 /
    dla_34) must agree with the keys when given; ``class_names`` is needed for a class count other
    than KITTI's three."""
    from rtm3d_core.model import build_model

    state = official_state_dict(data)
    if state is None:
        if isinstance(data, Mapping) and data.get("format") == FORMAT:
            raise KM3DFormatError(f"{where}: already an RTM3D checkpoint: use it as it is")
        raise KM3DFormatError(f"{where}: not a checkpoint of the authors' KM3D release (no hm.* / hps.* keys)")
    found = detect_arch(state, where)
    if arch is not None and arch != found:
        raise KM3DFormatError(f"{where}: --arch {arch} given but the file holds a {found} network")
    for name in ("hm.2.weight", "hm.0.weight"):
        if name not in state:
            raise KM3DFormatError(f"{where}: key {name} is missing (their heads are a 3x3 conv, ReLU, 1x1 conv)")
    num_classes, head_conv = int(state["hm.2.weight"].shape[0]), int(state["hm.0.weight"].shape[0])
    if class_names is None:
        if num_classes != len(KITTI_CLASSES):
            raise KM3DFormatError(f"{where}: hm has {num_classes} classes; "
                                  f"the KITTI release has 3 ({', '.join(KITTI_CLASSES)}): "
                                  f"name them with rtm3d-import --classes")
        class_names = KITTI_CLASSES
    if len(class_names) != num_classes:
        raise KM3DFormatError(f"{where}: {len(class_names)} class names for hm's {num_classes} channels")
    config = km3d_config(found, class_names, head_conv)
    converted = convert_state_dict(state, found, build_model(config.model).state_dict(), where)
    epoch = data.get("epoch") if isinstance(data, Mapping) else None
    source = {"format": "km3d", "arch": found, "file": os.path.abspath(where),
              "epoch": int(epoch) if isinstance(epoch, (int, float)) and math.isfinite(epoch) else None,
              "release": "github.com/Banconxuan/RTM3D (KM3D / RTM3D++)"}
    return {"format": FORMAT, "version": CHECKPOINT_VERSION, "config": config.to_dict(),
            "class_names": list(class_names), "dim_stats": DimensionStats.defaults(class_names).to_dict(),
            "state_dict": converted,
            "extra": {"training_camera": km3d_training_camera(config.model.input_size).to_dict(),
                      "data_domain": DATA_DOMAIN, "imported_from": source}}


# --------------------------------------------------------------------------- what the heads mean
def output_to_input_coords(u_out: np.ndarray) -> np.ndarray:
    """Their output-map coordinates -> network-input pixels: u_in = 4 u_out (module docstring)."""
    return np.asarray(u_out, dtype=np.float64) * OUTPUT_STRIDE


def decode_alpha(rot: np.ndarray) -> np.ndarray:
    """Observation angle alpha from their 8 rot numbers, channels last: [..., 8] -> [...] (module
    docstring: bin by rot[1] > rot[5], atan of the sine/cosine ratio)."""
    r = np.asarray(rot, dtype=np.float64)
    with np.errstate(divide="ignore", invalid="ignore"):
        first = np.arctan(r[..., 2] / r[..., 3]) - 0.5 * np.pi
        second = np.arctan(r[..., 6] / r[..., 7]) + 0.5 * np.pi
    return np.where(r[..., 1] > r[..., 5], first, second)


def rotation_y(alpha: np.ndarray, center_u: np.ndarray, P: np.ndarray) -> np.ndarray:
    """Their rotation_y: alpha + atan2(u_8 - cx, fx), wrapped once into [-pi, pi] as they do."""
    P = np.asarray(P, dtype=np.float64)
    ry = np.asarray(alpha, dtype=np.float64) + np.arctan2(np.asarray(center_u, np.float64) - P[0, 2], P[0, 0])
    return np.where(ry > np.pi, ry - 2 * np.pi, np.where(ry < -np.pi, ry + 2 * np.pi, ry))


def decode_dimensions(dim: np.ndarray) -> np.ndarray:
    """(h, w, l) in metres [N, 3]: theirs raw, floored at MIN_DIMENSION (their decode lets a negative
    size through; the solver cannot use one)."""
    return np.maximum(np.asarray(dim, dtype=np.float64).reshape(-1, 3), MIN_DIMENSION)


def box_score(prob: np.ndarray) -> np.ndarray:
    """sigmoid(prob): their estimate of the box's 3D IoU, the factor on the heatmap score."""
    return 1.0 / (1.0 + np.exp(-np.asarray(prob, dtype=np.float64)))
