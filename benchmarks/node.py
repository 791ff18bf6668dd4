"""Per-frame latency of the rtm3d node, end-to-end latency over DDS, and memory growth.

    .venv/bin/python benchmarks/node.py --checkpoint models/rtm3d_demo.pt --precisions fp32 bf16 --frames 100 --no-dds
    .venv/bin/python benchmarks/node.py --checkpoint models/rtm3d_demo.pt --scene noise --no-dds   # 20-box stress
    # untrained, paper size:
    .venv/bin/python benchmarks/node.py --input-size 1280 384 --head-width 64 --frames 40 --no-dds

``--precisions`` runs step 1 once per precision (rtm3d_core.core.precision) and prints them side by side
with the speed-up; targets on the 2-core development machine: total <= 60 ms at 640x192 and <= 150 ms
at 1280x384 in bf16, with everything but the network <= 15 % of the total.

1. FrameProcessor (no DDS), medians over ``--frames`` frames of conversion (Image -> BGR), preprocess,
   network, decode + 3D solve, message building and total. The input (``--scene``):

   * ``synthetic`` (default): ``--scene-frames`` (20) KITTI-like frames from rtm3d-synth's generator
     (seed 4242, ``--image-size``, each with its own P2), cycled, at the checkpoint's thresholds: the
     load of a street scene (about 5 objects a frame, like KITTI's 5.4 labelled objects per frame);
   * ``noise``: one random-noise image at score threshold 0 and ``--max-detections`` (20): every
     frame has 20 boxes (mostly junk, which the solver needs the most iterations for): a stress case.

   Message building is reported twice: every output built (Detection3DArray, Detection2DArray and the
   MarkerArray: rviz and a rosbag recorder attached) and detections only (the node builds the 2D
   array and the markers only while they have subscribers).
2. RSS (/proc/self/status VmRSS) after a warm-up and after those frames; target growth <= 5 %.
3. The node over Fast DDS in this process: a camera publishing Image + CameraInfo at 30 Hz for
   ``--dds-seconds``; median / p90 / max of (Detection3DArray received - Image published), the
   processed rate and the frames dropped by the latest-frame mailbox.
"""
from __future__ import annotations

import argparse
import os
import statistics
import sys
import threading
import time
from pathlib import Path
from typing import Dict, List

os.environ.setdefault("OMP_NUM_THREADS", "2")  # the development machine's two cores
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np
import torch
from builtin_interfaces.msg import Time
from std_msgs.msg import Header

from msg_adapters import bgr_to_image_msg, projection_to_camera_info
from rtm3d_core.core.config import RTM3DConfig
from rtm3d_core.inference.detector import Detector
from rtm3d_core.core.precision import PRECISIONS
from rtm3d_core.inference.far_field import FarFieldConfig
from rtm3d_core.core.encoding import DimensionStats
from rtm3d_core.model.build import build_model
from rtm3d_ros.frame_processor import FrameProcessor, Skip
from rtm3d_ros.params import NodeSettings

P2 = np.array([[7.070493e02, 0.0, 6.040814e02, 4.575831e01], [0.0, 7.070493e02, 1.805066e02, -3.454157e-01],
               [0.0, 0.0, 1.0, 4.981016e-03]])


def rss_mib() -> float:
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024.0
    return float("nan")


def make_detector(args, precision: str = "auto") -> Detector:
    if args.checkpoint:
        return Detector.from_checkpoint(args.checkpoint, device=args.device, precision=precision,
                                        far_field=FarFieldConfig(zoom=args.far_field_zoom))
    torch.manual_seed(0)
    cfg = RTM3DConfig()
    cfg.model.backbone = args.backbone
    cfg.model.head_width = args.head_width
    cfg.model.input_size = tuple(args.input_size)
    return Detector(build_model(cfg.model), cfg, DimensionStats.defaults(cfg.model.class_names), args.device,
                    precision, far_field=FarFieldConfig(zoom=args.far_field_zoom))


def camera(args):
    w, h = args.image_size
    img = np.random.default_rng(0).integers(0, 255, (h, w, 3), dtype=np.uint8)
    # P2 belongs to a 1242x375 image: scale it with the image so the boxes stay plausible.
    sx, sy = w / 1242.0, h / 375.0
    P = np.diag([sx, sy, 1.0]) @ P2
    header = Header(stamp=Time(sec=1, nanosec=0), frame_id="camera_optical_frame")
    return img, P, header


def scene_frames(args):
    """(image messages, their P2s, settings) for ``--scene``."""
    header = Header(stamp=Time(sec=1, nanosec=0), frame_id="camera_optical_frame")
    if args.scene == "noise":
        img, P, _ = camera(args)
        return [bgr_to_image_msg(img, header)], [P], NodeSettings(
            score_threshold=0.0, keypoint_threshold=0.0, max_detections=args.max_detections)
    from rtm3d_core.synth.dataset import frame_rng, render_frame

    msgs, Ps = [], []
    for i in range(args.scene_frames):
        frame = render_frame(frame_rng(4242, i), tuple(args.image_size))
        msgs.append(bgr_to_image_msg(frame.image_left, header))
        Ps.append(frame.calib.P2)
    return msgs, Ps, NodeSettings()


def per_frame(args, detector: Detector) -> Dict[str, float]:
    msgs, Ps, settings = scene_frames(args)
    proc = FrameProcessor(detector, settings)
    w, h = args.image_size

    def run(i: int):
        k = i % len(msgs)
        # One CameraInfo per frame: each synthetic frame has its own P (cheap, and the node does the same).
        proc.on_camera_info(projection_to_camera_info(Ps[k], w, h, msgs[k].header))
        msgs[k].header.stamp.nanosec = i  # a new frame each time, as a camera would send
        result = proc.process(msgs[k])
        assert not isinstance(result, Skip), result
        return result

    for i in range(5):  # warm-up: allocator, torch kernels
        run(i)
    rss0 = rss_mib()
    rows: Dict[str, List[float]] = {}
    n_dets: List[int] = []
    t0 = time.perf_counter()
    for i in range(args.frames):
        result = run(i)
        n_dets.append(len(result.detections))
        t = result.timings
        for k, v in t.items():
            rows.setdefault(k, []).append(v)
        # What the frame costs when only the 3D detections are subscribed (the default): the other
        # builders' time taken out of this same frame.
        lean = t["total"] - t["messages_2d"] - t["markers"]
        rows.setdefault("total_lean", []).append(lean)
        rows.setdefault("share_all", []).append(1.0 - t["network"] / t["total"])
        rows.setdefault("share_lean", []).append(1.0 - t["network"] / lean)
    wall = time.perf_counter() - t0
    rss1 = rss_mib()
    out = {k: statistics.median(v) for k, v in rows.items()}
    out.update(rss0=rss0, rss1=rss1, fps=args.frames / wall, detections=statistics.median(n_dets),
               mean_detections=statistics.mean(n_dets),
               far_field_share=sum(v > 0 for v in rows.get("far_field", [])) / max(args.frames, 1))
    return out


def over_dds(args, detector: Detector) -> Dict[str, float]:
    import rclpy
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    from rclpy.parameter import Parameter
    from rclpy.qos import QoSProfile, qos_profile_sensor_data
    from sensor_msgs.msg import CameraInfo, Image
    from vision_msgs.msg import Detection3DArray

    from rtm3d_ros.node import Rtm3dNode

    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    ctx = Context()
    rclpy.init(context=ctx, domain_id=1 + os.getpid() % 200)
    img, P, header = camera(args)
    node = Rtm3dNode(detector=detector, context=ctx, namespace="/bench", parameter_overrides=[
        Parameter("score_threshold", value=0.0), Parameter("keypoint_threshold", value=0.0),
        Parameter("max_detections", value=args.max_detections)])
    peer = Node("bench_camera", context=ctx, namespace="/bench")
    sent: Dict[int, float] = {}
    got: List[float] = []
    lock = threading.Lock()

    def on_detections(msg: Detection3DArray) -> None:
        now = time.monotonic()
        with lock:
            got.append(now - sent[msg.header.stamp.nanosec])

    pub_img = peer.create_publisher(Image, "image", qos_profile_sensor_data)
    pub_info = peer.create_publisher(CameraInfo, "camera_info", qos_profile_sensor_data)
    peer.create_subscription(Detection3DArray, "detections", on_detections, QoSProfile(depth=100))
    # The node's own executor (rtm3d_ros.node.main). rclpy's MultiThreadedExecutor (3 threads), used here before,
    # starved the node's worker on a 2-core AMD EPYC: 2 of 240 frames processed, 5 s latency (demo model).
    executor = SingleThreadedExecutor(context=ctx)
    executor.add_node(node)
    executor.add_node(peer)
    spinner = threading.Thread(target=executor.spin, daemon=True)
    spinner.start()
    try:
        deadline = time.monotonic() + 10.0
        while (pub_img.get_subscription_count() == 0 or node.pub_detections.get_subscription_count() == 0) \
                and time.monotonic() < deadline:
            time.sleep(0.05)
        info = projection_to_camera_info(P, img.shape[1], img.shape[0], header)
        msg = bgr_to_image_msg(img, header)
        n = int(args.dds_seconds * 30)
        start = time.monotonic()
        for i in range(1, n + 1):
            msg.header.stamp.nanosec = info.header.stamp.nanosec = i
            pub_info.publish(info)
            with lock:
                sent[i] = time.monotonic()
            pub_img.publish(msg)
            time.sleep(max(0.0, start + i / 30.0 - time.monotonic()))
        time.sleep(1.0)  # let the last frame through
        stats = node.stats.snapshot()
        with lock:
            lat = sorted(got)
        wall = time.monotonic() - start
    finally:
        executor.shutdown(timeout_sec=5.0)
        node.destroy_node()
        peer.destroy_node()
        rclpy.try_shutdown(context=ctx)
    if not lat:
        return {"received": 0}
    return {"sent": n, "received": stats.received, "processed": len(lat), "dropped": stats.dropped,
            "rate": len(lat) / wall, "median": statistics.median(lat) * 1e3,
            "p90": lat[int(0.9 * (len(lat) - 1))] * 1e3, "max": lat[-1] * 1e3,
            "node_latency": stats.latency_ms or float("nan")}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--input-size", type=int, nargs=2, default=[1280, 384], metavar=("W", "H"))
    parser.add_argument("--image-size", type=int, nargs=2, default=[1242, 375], metavar=("W", "H"))
    parser.add_argument("--head-width", type=int, default=64)
    parser.add_argument("--backbone", default="resnet18")
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--scene", choices=["synthetic", "noise"], default="synthetic",
                        help="synthetic street frames at the checkpoint's thresholds (default), or the 20-box "
                        "noise-image stress case")
    parser.add_argument("--scene-frames", type=int, default=20, help="synthetic frames to cycle through")
    parser.add_argument("--max-detections", type=int, default=20, help="boxes per frame of --scene noise")
    parser.add_argument("--frames", type=int, default=2000)
    parser.add_argument("--dds-seconds", type=float, default=5.0)
    parser.add_argument("--no-dds", action="store_true", help="skip the DDS part")
    parser.add_argument("--checkpoint", default=None, help="a real model (e.g. models/rtm3d_demo.pt) instead of an "
                        "untrained one; its input size and head width then apply")
    parser.add_argument("--precisions", nargs="+", default=["auto"], choices=list(PRECISIONS),
                        help="network precisions to time side by side (default auto)")
    parser.add_argument("--far-field-zoom", type=float, default=2.0,
                        help="the Detector's far-field pass (default 2, the node's default; 0 = one network pass)")
    args = parser.parse_args()
    torch.set_num_threads(int(os.environ.get("OMP_NUM_THREADS", "2")))
    results = {}
    for precision in args.precisions:
        detector = make_detector(args, precision)
        results[detector.precision.describe()] = per_frame(args, detector)
    cfg = detector.config.model
    print(f"rtm3d node benchmark: {args.checkpoint or 'untrained'} {cfg.backbone} head {cfg.head_width}, input "
          f"{cfg.input_size[0]}x{cfg.input_size[1]}, image {args.image_size[0]}x{args.image_size[1]} bgr8, "
          f"{args.device}, torch threads {torch.get_num_threads()}, {args.frames} frames")
    names = list(results)
    r = results[names[-1]]
    scene = (f"{args.scene_frames} synthetic street frames, {r['mean_detections']:.1f} detections/frame on average"
             if args.scene == "synthetic" else f"noise image, {r['detections']:.0f} detections/frame")
    print(f"\nper frame (FrameProcessor, no DDS; medians; {scene})")
    print(f"  {'stage (ms)':<34}" + "".join(f"{n.split(' (')[0]:>26}" for n in names))
    for key, label in [("conversion", "conversion (Image -> BGR)"), ("preprocess", "preprocess (fit, normalise)"),
                       ("network", "network (both passes)"), ("decode", "decode + 3D solve"),
                       ("far_field", "far-field pass (of the above)"),
                       ("messages_3d", "Detection3DArray"), ("messages_2d", "Detection2DArray"),
                       ("markers", "MarkerArray"), ("total", "total, every output"),
                       ("total_lean", "total, detections only")]:
        print(f"  {label:<34}" + "".join(f"{results[n][key]:>26.2f}" for n in names))
    print(f"  {'frames/s':<34}" + "".join(f"{results[n]['fps']:>26.1f}" for n in names))
    print(f"  {'frames with the far-field pass':<34}" + "".join(
        f"{100 * results[n]['far_field_share']:>25.0f}%" for n in names))
    print(f"  {'non-network share, every output':<34}" + "".join(
        f"{100 * results[n]['share_all']:>25.1f}%" for n in names))
    print(f"  {'non-network share, detections only':<34}" + "".join(
        f"{100 * results[n]['share_lean']:>25.1f}%" for n in names))
    if len(names) > 1:
        print(f"  total speed-up {names[-1]} vs {names[0]}: {results[names[0]]['total'] / r['total']:.2f}x")
    growth = 100.0 * (r["rss1"] - r["rss0"]) / r["rss0"]
    verdict = "ok" if growth <= 5.0 else "ABOVE TARGET"
    print(f"\nmemory: RSS {r['rss0']:.1f} MiB after warm-up, {r['rss1']:.1f} MiB after {args.frames} frames: "
          f"{growth:+.2f} % (target <= 5 %: {verdict})")
    if not args.no_dds:
        d = over_dds(args, detector)
        if not d.get("received"):
            print("\nDDS: no detections received (discovery failed?)")
            return 1
        print(f"\nend to end over DDS, 30 Hz input for {args.dds_seconds:g} s: {d['processed']} of {d['sent']} frames "
              f"processed ({d['rate']:.1f} Hz), {d['dropped']} dropped by the latest-frame mailbox")
        print(f"  latency image published -> Detection3DArray received: median {d['median']:.1f} ms, "
              f"p90 {d['p90']:.1f} ms, max {d['max']:.1f} ms (node's own arrival -> publish median "
              f"{d['node_latency']:.1f} ms)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
