"""Network runners: the one step of the Detector that differs between backends.

A runner takes the normalised input batch [N, 3, H, W] (float32, RGB; ``Detector.preprocess``) and
returns the network's outputs as a dict head name -> fp32, channels-first, contiguous CPU-or-device
tensor: exactly what rtm3d_core.inference.decode reads. Decoding, the solver and the ROS messages after it are
the same code whichever runner produced the maps.

    TorchRunner(model, device, precision)   torch, in rtm3d_core.core.precision's fp32 / bf16 / fp16
    OnnxRunner(path_or_bytes)               ONNX Runtime on the best execution provider installed

``BACKENDS`` names the choices of ``backend`` (node parameter, ``--backend``). ``auto``
(:func:`choose_backend`): an ``.onnx`` file runs on onnxruntime; a ``.pt`` runs on whichever runtime is
faster for RTM3D on this machine, by a rule measured here (README "Which backend where"): torch where
it runs bf16 natively (a CPU with AMX / AVX512-BF16: 3-4x its fp32) and on CUDA; onnxruntime fp32 on
a CPU without native bf16 (AVX2 only: ONNX Runtime 85 ms against torch fp32's 99 ms at 640x192 on 2
cores, and torch's bf16 is emulated there, 8x slower), when onnxruntime is installed.
"""
from __future__ import annotations

import os
from typing import Dict, List, Optional, Protocol, Sequence, Tuple, Union

import numpy as np
import torch

from rtm3d_core.core.config import RUNTIME_BACKENDS as BACKENDS
from rtm3d_core.core.precision import Precision, cpu_bf16_features, resolve_precision

# Best first. TensorRT and CUDA come with the onnxruntime-gpu wheel (TensorRT also needs its libraries);
# the pinned CPU wheel has only the CPU provider.
PREFERRED_PROVIDERS = ("TensorrtExecutionProvider", "CUDAExecutionProvider", "CPUExecutionProvider")


class BackendError(ValueError):
    """A backend name, model file or provider that cannot be used; the message is one line."""


class NetworkRunner(Protocol):
    """What the Detector calls: normalised images [N, 3, H, W] -> fp32 outputs by head name."""

    backend: str
    device: torch.device
    precision: Precision

    def __call__(self, images: torch.Tensor) -> Dict[str, torch.Tensor]: ...

    def describe(self) -> str: ...


def resolve_backend(backend: str, path: Union[str, "os.PathLike[str]"]) -> str:
    """'auto' | 'torch' | 'onnxruntime' and the model file -> 'torch' or 'onnxruntime'."""
    name = str(backend).lower().strip()
    if name not in BACKENDS:
        raise BackendError(f"unknown backend {backend!r} (use one of {', '.join(BACKENDS)})")
    is_onnx = os.fspath(path).lower().endswith(".onnx")
    if name == "auto":
        return "onnxruntime" if is_onnx else "torch"
    if name == "torch" and is_onnx:
        raise BackendError(f"{os.fspath(path)}: backend torch needs a .pt checkpoint; an .onnx file runs "
                           f"with backend onnxruntime (or auto)")
    return name


def choose_backend(backend: str, path: Union[str, "os.PathLike[str]"], device: Union[str, torch.device],
                   precision: str = "auto") -> Tuple[str, str]:
    """(``resolve_backend``'s choice, why: '' unless ``auto`` decided) for this model file on this machine."""
    kind = resolve_backend(backend, path)
    if str(backend).lower().strip() != "auto" or kind == "onnxruntime":
        return kind, ""
    dev = torch.device(device)
    if dev.type != "cpu":
        return "torch", f"auto: torch on {dev.type}"
    if str(precision).lower() not in ("auto", "fp32"):
        return "torch", f"auto: torch for precision {precision}"
    if resolve_precision(precision, dev).name == "bf16":
        return "torch", f"auto: torch bf16, this CPU has native bf16 ({cpu_bf16_features()})"
    try:
        import onnxruntime  # noqa: F401 -- only whether it is installed
    except ImportError:
        return "torch", "auto: torch fp32 (onnxruntime is not installed)"
    return "onnxruntime", "auto: onnxruntime fp32, faster than torch fp32 on a CPU without native bf16"


class TorchRunner:
    """The torch module in a Precision (autocast dtype and memory layout)."""

    backend = "torch"

    def __init__(self, model: torch.nn.Module, device: torch.device, precision: Union[str, Precision] = "auto") -> None:
        self.device = device
        self.precision = precision if isinstance(precision, Precision) else resolve_precision(precision, device)
        self.model = self.precision.prepare_model(model.to(device).eval())

    def __call__(self, images: torch.Tensor) -> Dict[str, torch.Tensor]:
        outputs = self.precision.run(self.model, images)
        if self.device.type == "cuda":
            torch.cuda.synchronize(self.device)
        return outputs

    def describe(self) -> str:
        """e.g. 'torch bf16 channels_last (auto: cpu amx+avx512_bf16)'."""
        return f"torch {self.precision.describe()}"


def choose_providers(available: Sequence[str]) -> List[str]:
    """The preferred providers among ``available`` (onnxruntime.get_available_providers()), best first;
    CPU is always last."""
    chosen = [p for p in PREFERRED_PROVIDERS if p in available]
    return chosen if "CPUExecutionProvider" in chosen else chosen + ["CPUExecutionProvider"]


def _provider_options(providers: Sequence[str], device: torch.device) -> List[Tuple[str, Dict[str, str]]]:
    index = str(device.index or 0)
    options: List[Tuple[str, Dict[str, str]]] = []
    for name in providers:
        if name == "TensorrtExecutionProvider":
            options.append((name, {"device_id": index, "trt_fp16_enable": "False"}))
        elif name == "CUDAExecutionProvider":
            options.append((name, {"device_id": index}))
        else:
            options.append((name, {}))
    return options


class OnnxRunner:
    """An ONNX Runtime session of an rtm3d-export model (a path or the model's bytes).

    Providers: ``providers`` if given, else the best installed (TensorRT, CUDA, CPU); ONNX Runtime
    falls back along the list when one fails to start (TensorRT without its libraries), and
    ``provider`` is the one the session really uses. CPU threads: ``threads`` or torch's
    (``torch.get_num_threads()``, which follows OMP_NUM_THREADS), so both backends use the same cores.
    """

    backend = "onnxruntime"

    def __init__(self, model: Union[str, "os.PathLike[str]", bytes], device: Union[str, torch.device] = "cpu",
                 providers: Optional[Sequence[str]] = None, threads: Optional[int] = None,
                 where: str = "") -> None:
        import onnxruntime as ort

        self.where = where or (os.fspath(model) if not isinstance(model, bytes) else "model")
        self.device = torch.device("cpu")  # inputs and outputs live in host memory
        # The exported graph is fp32; the Detector feeds it NCHW (the precision's layout).
        self.precision = Precision("fp32", "cpu", channels_last=False, requested="fp32")
        gpu = torch.device(device) if str(device).startswith("cuda") else torch.device("cuda", 0)
        available = ort.get_available_providers()
        wanted = list(providers) if providers is not None else choose_providers(available)
        if gpu.type == "cuda" and str(device).startswith("cuda") and wanted == ["CPUExecutionProvider"]:
            raise BackendError(f"{self.where}: device {device} asked, but this onnxruntime has no GPU execution "
                               f"provider (available: {', '.join(available)}; install onnxruntime-gpu)")
        missing = [p for p in wanted if p not in available]
        if missing:
            raise BackendError(f"{self.where}: onnxruntime execution provider(s) {missing} not installed "
                               f"(available: {', '.join(available)})")
        options = ort.SessionOptions()
        self.threads = int(threads or torch.get_num_threads())
        options.intra_op_num_threads = self.threads
        options.inter_op_num_threads = 1
        options.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
        options.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
        options.log_severity_level = 3  # errors only: the provider fallback is reported by `provider`
        source = model if isinstance(model, bytes) else os.fspath(model)
        try:
            self.session = ort.InferenceSession(source, sess_options=options,
                                                providers=_provider_options(wanted, gpu))
        except Exception as exc:  # noqa: BLE001 -- ORT raises its own Fail/InvalidGraph/... types
            text = str(exc).strip().splitlines()
            raise BackendError(f"{self.where}: onnxruntime cannot load the model "
                               f"({type(exc).__name__}: {text[0][:200] if text else ''})") from None
        self.provider = self.session.get_providers()[0]
        self.providers = tuple(self.session.get_providers())
        inp = self.session.get_inputs()[0]
        self.input_name = inp.name
        self.output_names = [o.name for o in self.session.get_outputs()]
        self.output_shapes = [list(o.shape) for o in self.session.get_outputs()]
        # Fixed (int) or symbolic (str / None) H and W of the graph's input.
        h, w = inp.shape[2], inp.shape[3]
        self.input_size: Optional[Tuple[int, int]] = (
            (int(w), int(h)) if isinstance(w, int) and isinstance(h, int) else None)
        self.metadata: Dict[str, str] = dict(self.session.get_modelmeta().custom_metadata_map)

    def __call__(self, images: torch.Tensor) -> Dict[str, torch.Tensor]:
        feed = np.ascontiguousarray(images.detach().to("cpu", torch.float32).numpy())
        outputs = self.session.run(self.output_names, {self.input_name: feed})
        return {name: torch.from_numpy(np.ascontiguousarray(v, dtype=np.float32))
                for name, v in zip(self.output_names, outputs)}

    def describe(self) -> str:
        """e.g. 'onnxruntime fp32 (CPUExecutionProvider, 2 threads)'."""
        threads = (f", {self.threads} thread{'s' if self.threads != 1 else ''}"
                   if self.provider == "CPUExecutionProvider" else "")
        # rtm3d_core.deploy.quantize marks its models; the outputs are fp32 either way
        kind = self.metadata.get("rtm3d_quantization", "fp32")
        return f"onnxruntime {kind} ({self.provider}{threads})"
