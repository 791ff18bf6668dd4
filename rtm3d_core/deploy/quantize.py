"""int8 static quantisation of an rtm3d-export model with ONNX Runtime (CPU).

    rtm3d-quantize MODEL.onnx OUT.onnx [--frames 16] [--seed 4242] [--all-ops]

Calibration runs the fp32 model over synthetic frames rendered like rtm3d-synth's (``--seed``: pick one
the evaluation never uses), pre-processed exactly as the Detector does (fit to the input size, RGB,
ImageNet normalisation). QDQ format, int8 weights per output channel, uint8 activations, MinMax
calibration, **convolutions only** by default: quantising everything ONNX Runtime can (``--all-ops``:
also KFPN's resize / softmax / weighted sum and the adds) cost the demo model 7 points of Car AP_BEV
on 100 unseen frames, convolutions only 1.5 (README, figures). The RTM3D metadata is copied, so the
result runs anywhere the fp32 export does (``Detector.from_file("int8.onnx")``).

Whether it pays is measured, not assumed: ``benchmarks/network.py --int8`` (speed) and rtm3d-detect +
rtm3d-eval on unseen frames (accuracy; README).
"""
from __future__ import annotations

import logging
import os
import tempfile
from typing import Iterator, List, Optional, Sequence, Tuple

import numpy as np

from rtm3d_core.core.encoding import normalize_image
from rtm3d_core.core.preprocess import fit_to_input


def synthetic_calibration(size: Tuple[int, int], frames: int = 32, seed: int = 4242) -> List[np.ndarray]:
    """``frames`` network inputs [1, 3, H, W] float32 from rtm3d-synth's renderer (seed ``seed``)."""
    from rtm3d_core.synth.dataset import frame_rng, render_frame

    out = []
    for k in range(int(frames)):
        image = render_frame(frame_rng(seed, k))[0]  # BGR, like cv2.imread of rtm3d-synth's PNG
        fitted, _ = fit_to_input(image, tuple(size))
        out.append(normalize_image(fitted[..., ::-1])[None].astype(np.float32))
    return out


class _Reader:
    """onnxruntime.quantization.CalibrationDataReader over a list of inputs."""

    def __init__(self, name: str, inputs: Sequence[np.ndarray]) -> None:
        self._it: Iterator[np.ndarray] = iter(inputs)
        self.name = name

    def get_next(self):
        x = next(self._it, None)
        return None if x is None else {self.name: x}

    def rewind(self) -> None:  # not needed by MinMax; present for the interface
        pass


CONV_ONLY = ("Conv",)


def quantize_static_bytes(model_bytes: bytes, calibration: Sequence[np.ndarray],
                          op_types: Optional[Sequence[str]] = CONV_ONLY) -> bytes:
    """The int8 (QDQ) model of an fp32 export, with its metadata_props kept; ``op_types`` None
    quantises every op type ONNX Runtime can."""
    import onnx
    from onnxruntime.quantization import CalibrationMethod, QuantFormat, QuantType, quantize_static
    from onnxruntime.quantization.shape_inference import quant_pre_process

    src = onnx.load_from_string(model_bytes)
    name = src.graph.input[0].name
    with tempfile.TemporaryDirectory(prefix="rtm3d-quant-") as tmp:
        fp32, pre, int8 = (os.path.join(tmp, f) for f in ("fp32.onnx", "pre.onnx", "int8.onnx"))
        with open(fp32, "wb") as fh:
            fh.write(model_bytes)
        quant_pre_process(fp32, pre, skip_symbolic_shape=True)
        # The quantiser warns on the root logger for every bias computed in the graph (e.g. folded
        # batch norms): they stay fp32, which is what we want. Quiet it for this call only.
        root = logging.getLogger()
        level = root.level
        root.setLevel(logging.ERROR)
        try:
            quantize_static(pre, int8, _Reader(name, calibration), quant_format=QuantFormat.QDQ,
                            activation_type=QuantType.QUInt8, weight_type=QuantType.QInt8, per_channel=True,
                            calibrate_method=CalibrationMethod.MinMax,
                            op_types_to_quantize=list(op_types) if op_types else None)
        finally:
            root.setLevel(level)
        out = onnx.load(int8)
    del out.metadata_props[:]
    for p in src.metadata_props:
        entry = out.metadata_props.add()
        entry.key, entry.value = p.key, p.value
    entry = out.metadata_props.add()
    what = "convolutions" if op_types == CONV_ONLY else ("all ops" if not op_types else "+".join(op_types))
    entry.key, entry.value = "rtm3d_quantization", f"int8 static ({what})"
    return out.SerializeToString()
