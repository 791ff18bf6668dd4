"""Network forward-time benchmark (paper Table 1/2 'Time' is for the whole pipeline on a 1080Ti).

    python benchmarks/network.py [--sizes 640 192 1280 384] [--runs 5] [--threads N] [--devices cpu cuda]

Prints, per input size x backbone x head width x device, the median forward time of an untrained
network (weights do not change the time) under torch.inference_mode(), batch 1, in three modes
measured in the same run: fp32 NCHW (contiguous), fp32 channels_last and bf16 autocast +
channels_last (rtm3d_core.core.precision; on CUDA fp16/bf16 autocast), and ONNX Runtime fp32 (the
rtm3d-export graph of the same network through rtm3d_core.inference.backends.OnnxRunner, best provider
installed, the same thread count; ``--no-onnx`` skips it), with the ratios to fp32 NCHW. With
``--int8`` also ONNX Runtime int8 (static QDQ quantisation, calibrated on ``--calibration-frames``
rtm3d-synth frames; speed only, the accuracy cost is ``benchmarks/quantize_accuracy.py``).
``time_forward`` is importable for other benchmarks (e.g. a pre-processing + decode + solve ratio).
"""
from __future__ import annotations

import argparse
import statistics
import sys
import time
from typing import Dict, List, Sequence, Tuple

import torch

try:
    from rtm3d_core.core.config import ModelConfig
    from rtm3d_core.model import build_model
except ImportError:  # run as a script from a checkout: put the repository on the path
    import os

    sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    from rtm3d_core.core.config import ModelConfig
    from rtm3d_core.model import build_model


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def time_forward(
    backbone: str,
    head_width: int,
    size: Tuple[int, int] = (1280, 384),
    device: str = "cpu",
    runs: int = 5,
    warmup: int = 1,
    use_kfpn: bool = True,
    dtype: "torch.dtype | None" = None,
    channels_last: bool = False,
) -> Dict[str, float]:
    """Forward time of the network at input ``size`` (W, H), batch 1.

    Returns {"median_ms", "min_ms", "max_ms", "runs"}; ``warmup`` untimed runs come first (CUDA
    kernel selection, CPU allocator warm-up).
    """
    dev = torch.device(device)
    w, h = size
    model = build_model(ModelConfig(backbone=backbone, head_width=head_width, input_size=(w, h), use_kfpn=use_kfpn))
    model.to(dev).eval()
    x = torch.randn(1, 3, h, w, device=dev)
    if channels_last:
        model.to(memory_format=torch.channels_last)
    times: List[float] = []
    autocast = torch.autocast(device_type=dev.type, dtype=dtype, enabled=dtype is not None)
    with torch.inference_mode(), autocast:
        for i in range(warmup + runs):
            _sync(dev)
            t0 = time.perf_counter()
            # the input conversion is part of the cost of the layout (as in the Detector)
            xi = x.contiguous(memory_format=torch.channels_last) if channels_last else x
            {k: v.float() for k, v in model(xi).items()}
            _sync(dev)
            if i >= warmup:
                times.append((time.perf_counter() - t0) * 1e3)
    return {"median_ms": statistics.median(times), "min_ms": min(times), "max_ms": max(times), "runs": float(runs)}


def _onnx_model(backbone: str, head_width: int, size: Tuple[int, int], use_kfpn: bool) -> bytes:
    from rtm3d_core.core.config import RTM3DConfig
    from rtm3d_core.core.encoding import DimensionStats
    from rtm3d_core.deploy.export import export_model

    cfg = RTM3DConfig(model=ModelConfig(backbone=backbone, head_width=head_width, input_size=tuple(size),
                                        use_kfpn=use_kfpn))
    return export_model(build_model(cfg.model), cfg, DimensionStats.defaults(cfg.model.class_names))


def time_onnxruntime(model: bytes, size: Tuple[int, int] = (1280, 384), runs: int = 5, warmup: int = 1,
                     ) -> Dict[str, float]:
    """Forward time of an exported model (bytes) through OnnxRunner, batch 1; like time_forward,
    including the tensor <-> numpy conversions the Detector pays."""
    from rtm3d_core.inference.backends import OnnxRunner

    runner = OnnxRunner(model)
    w, h = size
    x = torch.randn(1, 3, h, w)
    times: List[float] = []
    for i in range(warmup + runs):
        t0 = time.perf_counter()
        runner(x)
        if i >= warmup:
            times.append((time.perf_counter() - t0) * 1e3)
    return {"median_ms": statistics.median(times), "min_ms": min(times), "max_ms": max(times), "runs": float(runs),
            "provider": runner.provider}


def time_pipeline(size: Tuple[int, int] = (1280, 384), runs: int = 20, seed: int = 3) -> Dict[str, float]:
    """Median pre-processing and decode + solve time per frame on a synthetic KITTI-sized frame,
    with the outputs a perfect network would give (so decoding sees a realistic object count)."""

    from rtm3d_core.core.config import RTM3DConfig, TargetConfig
    from rtm3d_core.training.data import _transform_boxes, labels_to_objects
    from rtm3d_core.inference.decode import decode_image
    from rtm3d_core.inference.detector import Detector
    from rtm3d_core.core.encoding import DimensionStats
    from rtm3d_core.training.oracle import oracle_outputs
    from rtm3d_core.synth.dataset import frame_rng, render_frame
    from rtm3d_core.training.targets import ObjectLabels, build_targets

    cfg = RTM3DConfig()
    cfg.model.input_size = tuple(size)
    cfg.model.head_width = 16  # the model is only used for its pre-processing here
    names = cfg.model.class_names
    stats = DimensionStats.defaults(names)
    detector = Detector(build_model(cfg.model), cfg, stats)
    best = None
    for k in range(20):  # the busiest of a few frames
        frame = render_frame(frame_rng(seed, k))
        if best is None or len(frame[2]) > len(best[2]):
            best = frame
    image, _, objects, calib = best
    labels = labels_to_objects(objects, names)
    h, w = image.shape[:2]
    _, transform = detector.preprocess(image)
    # labels in network-input pixels (the frame is shrunk when the input is smaller than 1242x375)
    labels = ObjectLabels(labels.class_index, labels.dimensions, labels.location, labels.rotation_y,
                          _transform_boxes(labels.box2d, transform.matrix(), tuple(size)))
    targets = build_targets(labels, transform.projection_to_input(calib.P2), tuple(size), stats, TargetConfig(),
                            len(names))
    outputs = oracle_outputs(targets)
    pre, dec, n = [], [], 0
    for _ in range(runs):
        t0 = time.perf_counter()
        detector.preprocess(image)
        t1 = time.perf_counter()
        dets = decode_image(outputs, calib.P2, transform, names, stats, cfg.decode, cfg.solver)
        t2 = time.perf_counter()
        pre.append((t1 - t0) * 1e3)
        dec.append((t2 - t1) * 1e3)
        n = len(dets)
    return {"preprocess_ms": statistics.median(pre), "decode_ms": statistics.median(dec),
            "objects": float(n), "labelled": float(len(labels))}


def main(argv: Sequence[str] = ()) -> int:
    p = argparse.ArgumentParser(description="RTM3D network forward-time benchmark")
    p.add_argument("--sizes", type=int, nargs="+", default=[640, 192, 1280, 384], metavar="W H",
                   help="input sizes as W H pairs (default 640 192 1280 384)")
    p.add_argument("--runs", type=int, default=5)
    p.add_argument("--warmup", type=int, default=1)
    p.add_argument("--threads", type=int, default=None, help="torch CPU threads (default: torch's default)")
    p.add_argument("--backbones", nargs="+", default=["resnet18", "dla34"])
    p.add_argument("--head-widths", type=int, nargs="+", default=[64])
    p.add_argument("--devices", nargs="+", default=None, help="default: cpu, plus cuda when available")
    p.add_argument("--no-kfpn", action="store_true")
    p.add_argument("--no-pipeline", action="store_true", help="skip the pre-processing + decode + solve timing")
    p.add_argument("--no-onnx", action="store_true", help="skip the ONNX Runtime column")
    p.add_argument("--stat", choices=["median", "min"], default="median",
                   help="per cell: median (default) or min of the runs (on a machine shared with other jobs "
                        "the fastest run is the closest to the uncontended time)")
    p.add_argument("--int8", action="store_true", help="also ONNX Runtime int8 (static quantisation) on the CPU")
    p.add_argument("--calibration-frames", type=int, default=8, help="rtm3d-synth frames calibrating int8 (default 8)")
    args = p.parse_args(list(argv) or None)
    if args.threads:
        torch.set_num_threads(args.threads)
    devices = args.devices or (["cpu"] + (["cuda"] if torch.cuda.is_available() else []))
    sizes = [(args.sizes[i], args.sizes[i + 1]) for i in range(0, len(args.sizes) - 1, 2)]
    reference = None
    stat = f"{args.stat}_ms"
    print(f"RTM3D forward, batch 1, KFPN {'off' if args.no_kfpn else 'on'}, torch {torch.__version__}, "
          f"CPU threads {torch.get_num_threads()}, {args.stat} of {args.runs} (one run: compare within a row)")
    if "cuda" in " ".join(devices):
        print(f"CUDA device: {torch.cuda.get_device_name(0)}")
    print(f"{'input':<9} {'backbone':<9} {'head':>4} {'device':<6} {'fp32 NCHW':>10} {'fp32 NHWC':>10} "
          f"{'low NHWC':>10} {'ORT fp32':>9} {'ORT int8':>9} {'NHWC/NCHW':>10} {'low/NCHW':>9} {'ORT/NCHW':>9} "
          f"{'int8/NCHW':>9}   (ms; low = bf16 on CPU, fp16 on CUDA; ORT = onnxruntime, speed-ups over fp32 NCHW)")
    providers = set()
    for (w, h) in sizes:
        for device in devices:
            low = torch.bfloat16 if device == "cpu" else torch.float16
            for backbone in args.backbones:
                for hw in args.head_widths:
                    t = [time_forward(backbone, hw, (w, h), device, args.runs, args.warmup, not args.no_kfpn,
                                      dtype, cl)[stat]
                         for dtype, cl in ((None, False), (None, True), (low, True))]
                    ort = int8 = float("nan")
                    if not args.no_onnx and device == "cpu":  # the ORT row uses the providers, not --devices
                        model = _onnx_model(backbone, hw, (w, h), not args.no_kfpn)
                        r = time_onnxruntime(model, (w, h), args.runs, args.warmup)
                        ort = r[stat]
                        providers.add(r["provider"])
                        if args.int8:
                            from rtm3d_core.deploy.quantize import quantize_static_bytes, synthetic_calibration

                            calib = synthetic_calibration((w, h), args.calibration_frames)
                            int8 = time_onnxruntime(quantize_static_bytes(model, calib), (w, h), args.runs,
                                                    args.warmup)[stat]
                    print(f"{f'{w}x{h}':<9} {backbone:<9} {hw:>4} {device:<6} "
                          f"{t[0]:>10.1f} {t[1]:>10.1f} {t[2]:>10.1f} "
                          f"{ort:>9.1f} {int8:>9.1f} {t[0] / t[1]:>9.2f}x {t[0] / t[2]:>8.2f}x {t[0] / ort:>8.2f}x "
                          f"{t[0] / int8:>8.2f}x", flush=True)
                    if backbone == "resnet18" and hw == 64 and device == "cpu" and (w, h) == sizes[-1]:
                        reference = (t[0], t[2])
    if providers:
        import onnxruntime

        print(f"onnxruntime {onnxruntime.__version__}, provider {', '.join(sorted(providers))}")
    w, h = sizes[-1]
    if not args.no_pipeline:
        p = time_pipeline((w, h))
        print(f"\npre-processing {p['preprocess_ms']:.1f} ms + decode and solve {p['decode_ms']:.1f} ms per frame "
              f"({p['objects']:.0f} objects decoded of {p['labelled']:.0f} labelled, synthetic 1242x375 frame)")
        if reference is not None:
            for name, ref in (("fp32", reference[0]), ("bf16", reference[1])):
                ratio = (p["preprocess_ms"] + p["decode_ms"]) / ref
                print(f"ratio to the ResNet-18 / head 64 CPU {name} forward at {w}x{h} ({ref:.0f} ms): "
                      f"{100 * ratio:.1f} % (target <= 10 % for fp32)")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
