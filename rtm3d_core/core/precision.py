"""Numeric precision of the network: one setting (``auto | fp32 | bf16 | fp16``) for every entry point.

Only the convolutional trunk, neck and heads run in reduced precision (``torch.autocast``; each
head's output layer computes in fp32 from the reduced-precision features, see model.heads); the
outputs are cast back to fp32 before anything reads them, so decoding (peaks, offsets, exp of log
depth, multi-bin angles), the solver and the training losses always see fp32. Weights stay fp32
(master weights in training; checkpoints on disk are fp32 whatever trained them).

``auto`` picks
  * on CPU: bf16 when the CPU computes bf16 natively - AVX512-BF16 or AMX (``torch.cpu._is_avx512_bf16_supported()``
    / ``torch.cpu._is_amx_tile_supported()``) - else fp32. Without them bf16 is emulated and slower than fp32,
    so ``auto`` never chooses it there. Not ``torch.ops.mkldnn._is_mkldnn_bf16_supported()``: that is true
    on any AVX-512 CPU, where oneDNN runs bf16 by conversion (measured on an Intel Xeon with AVX-512F and
    neither feature, the shipped model at KITTI size: 1180 ms a frame in bf16 against 415 in fp32).
  * on CUDA: bf16 where the GPU supports it (``torch.cuda.is_bf16_supported()``, Ampere and newer), else fp16.

channels_last (NHWC) memory layout goes with bf16 on CPU: oneDNN's AMX kernels only take bf16 in
NHWC. It is used for fp32 on CPU too: measured in one run on the development machine
(``benchmarks/network.py``), fp32 channels_last was 1.16-1.33x faster than NCHW for ResNet-18 and
DLA-34 at 640x192 and 1280x384.
"""
from __future__ import annotations

import contextlib
from dataclasses import dataclass
from typing import Callable, ContextManager, Dict, Optional, Union

import torch

PRECISIONS = ("auto", "fp32", "bf16", "fp16")
_DTYPES = {"fp32": None, "bf16": torch.bfloat16, "fp16": torch.float16}


class PrecisionError(ValueError):
    """A precision name is unknown or not usable on the requested device."""


def cpu_has_native_bf16() -> bool:
    """True when this CPU computes bf16 natively (AVX512-BF16 or AMX) and oneDNN is there to use it."""
    try:
        return bool(torch.backends.mkldnn.is_available() and _cpu_bf16_feature_names())
    except (AttributeError, RuntimeError):
        return False


def _cpu_bf16_feature_names() -> list:
    names = []
    for name, probe in (("amx", "_is_amx_tile_supported"), ("avx512_bf16", "_is_avx512_bf16_supported")):
        fn = getattr(torch.cpu, probe, None)
        try:
            if fn is not None and fn():
                names.append(name)
        except RuntimeError:
            pass
    return names


def cpu_bf16_features() -> str:
    """The CPU's bf16-relevant features as torch reports them, for logs (e.g. 'amx+avx512_bf16')."""
    return "+".join(_cpu_bf16_feature_names()) or "none"


@dataclass(frozen=True)
class Precision:
    """The resolved choice: ``name`` is fp32, bf16 or fp16; ``channels_last`` the memory layout."""

    name: str
    device_type: str
    channels_last: bool
    requested: str = "auto"

    @property
    def dtype(self) -> Optional[torch.dtype]:
        """The autocast dtype, None for fp32."""
        return _DTYPES[self.name]

    @property
    def layout(self) -> str:
        return "channels_last" if self.channels_last else "contiguous"

    def describe(self) -> str:
        """One phrase for logs and diagnostics, e.g. 'bf16 channels_last (auto: cpu amx+avx512_bf16)'."""
        why = ""
        if self.requested == "auto":
            why = f" (auto: {self.device_type}" + (f" {cpu_bf16_features()})" if self.device_type == "cpu" else ")")
        return f"{self.name} {self.layout}{why}"

    def autocast(self) -> ContextManager:
        """The autocast context of the network's forward (a no-op for fp32)."""
        if self.dtype is None:
            return contextlib.nullcontext()
        return torch.autocast(device_type=self.device_type, dtype=self.dtype)

    def prepare_model(self, model: torch.nn.Module) -> torch.nn.Module:
        """Put the (fp32) model into this precision's memory layout, in place."""
        if self.channels_last:
            model.to(memory_format=torch.channels_last)
        return model

    def prepare_input(self, images: torch.Tensor) -> torch.Tensor:
        """``images`` in this precision's memory layout (no copy when already in it)."""
        return images.contiguous(memory_format=torch.channels_last if self.channels_last else torch.contiguous_format)

    def run(self, model: Callable[[torch.Tensor], Dict[str, torch.Tensor]],
            images: torch.Tensor) -> Dict[str, torch.Tensor]:
        """model(images) in this precision; every output back in fp32, channels first, contiguous."""
        with self.autocast():
            outputs = model(self.prepare_input(images))
        return {k: v.float().contiguous() for k, v in outputs.items()}


def resolve_precision(requested: str, device: Union[str, torch.device],
                      bf16_supported: Optional[Callable[[], bool]] = None) -> Precision:
    """``requested`` (auto/fp32/bf16/fp16) on ``device`` -> Precision, or PrecisionError.

    ``bf16_supported`` replaces the capability probe (tests simulate a CPU without bf16).
    """
    name = str(requested).lower().strip()
    if name not in PRECISIONS:
        raise PrecisionError(f"unknown precision {requested!r} (use one of {', '.join(PRECISIONS)})")
    dev = torch.device(device)
    if dev.type == "cpu":
        native = (bf16_supported or cpu_has_native_bf16)()
        if name == "auto":
            name = "bf16" if native else "fp32"
        if name == "fp16":
            raise PrecisionError("precision fp16 is for CUDA devices; on the CPU use bf16 or fp32")
        # channels_last measured faster for fp32 as well (benchmarks/network.py)
        return Precision(name, "cpu", channels_last=True, requested=str(requested).lower())
    if dev.type == "cuda":
        bf16 = (bf16_supported or torch.cuda.is_bf16_supported)()
        if name == "auto":
            name = "bf16" if bf16 else "fp16"
        elif name == "bf16" and not bf16:
            raise PrecisionError(f"precision bf16 is not supported by {dev} (use fp16 or fp32)")
        # cuDNN picks its own layouts; channels_last pays off mainly with tensor cores.
        return Precision(name, "cuda", channels_last=name != "fp32", requested=str(requested).lower())
    raise PrecisionError(f"no precision support for device type {dev.type!r}")
