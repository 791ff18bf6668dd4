"""The rclpy node ``rtm3d``: a thin shell wiring topics, parameters, QoS and diagnostics to the
FrameProcessor (rtm3d_ros/frame_processor.py), which holds all per-frame logic. The wiring is
:class:`DetectionNodeMixin`, shared with the managed node ``rtm3d_lifecycle_node``
(rtm3d_ros/lifecycle_node.py), which runs the same steps one lifecycle transition at a time.

Topics (relative names, so ``__ns`` and remaps apply)::

    sub  image            sensor_msgs/Image            (compressed:=true -> <image>/compressed, CompressedImage)
    sub  camera_info      sensor_msgs/CameraInfo
    sub  <odom_topic>     nav_msgs/Odometry            (only with odom_topic set: the ego's motion for the tracker)
    pub  detections       vision_msgs/Detection3DArray (one per processed frame, header = image's)
    pub  detections_2d    vision_msgs/Detection2DArray
    pub  markers          visualization_msgs/MarkerArray
    pub  debug_image      sensor_msgs/Image            (drawn only while someone subscribes)
    pub  tracks           vision_msgs/Detection3DArray (tracking:=true; Detection3D.id = the track id)
    pub  tracked_objects  rtm3d_msgs/TrackedObject3DArray (tracking:=true; the same tracks with velocities)
    pub  track_markers    visualization_msgs/MarkerArray (tracking:=true; labels, velocity arrows, trails;
                                                          built only while someone subscribes)
    pub  /diagnostics     diagnostic_msgs/DiagnosticArray (~1 Hz)

Threading: the image callback only puts the newest message into a one-slot mailbox (replacing an
unprocessed one counts as a drop), and one worker thread processes the mailbox. So the node never
queues frames: when images come faster than the detector, latency stays about one processing time
and the frames in between are dropped, which is what a perception pipeline wants (yolo_ros and
image_pipeline's nodes behave the same through depth-1 queues). The executor thread stays free for
CameraInfo, parameters and diagnostics while the network runs.

Input health: an InputMonitor (rtm3d_ros/input_monitor.py) watches the image subscription: matched
publishers but no image for a few seconds, samples DDS reports lost, or a publisher with
incompatible QoS each give one warning (repeated at most every 30 s while it lasts) and a WARN in
/diagnostics naming the likely cause (full-size images over Fast DDS's default transports, a QoS
mismatch) and the fixes. CameraInfo problems are logged once per kind per 5 s (LogThrottle), so a
NaN P does not hide a negative focal; an implausible but usable CameraInfo is used, warned about
and reported in /diagnostics while it is in use.
"""
from __future__ import annotations

import contextlib
from dataclasses import replace
import re
import sys
import threading
import time
from typing import Any, Callable, Dict, List, Optional, Tuple, Union

import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from rcl_interfaces.msg import ParameterType, SetParametersResult
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup
from rclpy.clock import Clock, ClockType
from rclpy.event_handler import SubscriptionEventCallbacks, UnsupportedEventTypeError
from rclpy.exceptions import ParameterException
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile, ReliabilityPolicy, qos_policy_name_from_kind, qos_profile_sensor_data
from rclpy.qos_overriding_options import QoSOverridingOptions
from rclpy.time import Time
from nav_msgs.msg import Odometry
from rtm3d_msgs.msg import TrackedObject3DArray
from sensor_msgs.msg import CameraInfo, CompressedImage, Image
from visualization_msgs.msg import MarkerArray
from vision_msgs.msg import Detection2DArray, Detection3DArray

from rtm3d_core.inference.pipeline import build_detector, synthetic_only_warning
from rtm3d_core.inference.settings import PipelineSettings

from .frame_processor import (
    DetectorLike,
    FrameProcessor,
    FrameResult,
    LogThrottle,
    Skip,
    SkipReason,
)
from .diagnostics import FrameStats, diagnostic_status
from .input_monitor import InputMonitor
from .params import NODE_NAME, NodeSettings, ParamSpec, default_checkpoint, descriptor, params, validate

__all__ = ["DetectionNodeMixin", "Rtm3dNode", "StartupError", "main"]

THROTTLE_S = 5.0  # one line per problem per 5 s: a 30 Hz camera with a bad setting must not flood the log
DIAGNOSTICS_PERIOD_S = 1.0
OUTPUT_QOS = QoSProfile(depth=10)  # reliable, like image_pipeline's outputs; overridable per topic
# Best effort matches reliable and best-effort odometry publishers alike; depth for a 100 Hz source while
# the executor is busy for a few ms (a lost message only widens the interpolation).
ODOMETRY_QOS = QoSProfile(depth=20, reliability=ReliabilityPolicy.BEST_EFFORT)


class StartupError(RuntimeError):
    """A configuration the node cannot start with; the message is the single line main() prints."""


ImageMsg = Union[Image, CompressedImage]


class DetectionNodeMixin:
    """The wiring ``rtm3d_node`` (Rtm3dNode) and ``rtm3d_lifecycle_node`` (Rtm3dLifecycleNode) share,
    in the steps the lifecycle node runs one transition at a time: parameters
    (:meth:`_declare_parameters`), the detector (:meth:`_load_detector`, :meth:`_make_processor`), the
    outputs (:meth:`_create_outputs`, given the node's publisher factory), the inputs
    (:meth:`_subscribe`), the worker thread and the diagnostics timer, and every callback. Used with
    an rclpy ``Node`` (or ``LifecycleNode``) as the other base; holds no logic of its own beyond the
    wiring: the per-frame work is the FrameProcessor's."""

    processor: Optional[FrameProcessor] = None
    sub_image: Any = None
    sub_camera_info: Any = None
    sub_odometry: Any = None

    def _init_wiring(self) -> None:
        self._worker: Optional[threading.Thread] = None
        # The mailbox: (message, arrival time.monotonic()) of the newest unprocessed image, or None.
        self._mailbox: Optional[Tuple[ImageMsg, float]] = None
        self._cv = threading.Condition()
        self._stop = False
        self._diag_timer: Any = None
        self._loaded = False
        self._checkpoint = ""
        self._model_warning = ""  # a synthetic-only model's start-up warning, kept in /diagnostics
        self._logged_once: set = set()  # messages of CameraInfo issues that are logged only once
        self.stats = FrameStats()

    # ----------------------------------------------------------------- parameters
    def _declare_parameters(self, specs: Optional[List[ParamSpec]] = None, check: bool = True) -> Dict[str, Any]:
        """Declare ``specs`` (default: the node's table) and return their values; StartupError on the first
        value of the wrong type, or (``check``) malformed or out of range."""
        values = {}
        for spec in specs if specs is not None else params(default_checkpoint()):
            try:
                value = self._declare(spec)
            except ParameterException as exc:
                raise StartupError(f"invalid parameter {spec.name}: {exc}") from None
            reason = validate(spec.name, value) if check else None
            if reason:
                raise StartupError(f"invalid parameter: {reason}")
            values[spec.name] = value
        return values

    def _declare(self, spec: ParamSpec) -> Any:
        if spec.type == ParameterType.PARAMETER_STRING_ARRAY and not spec.default:
            # rclpy cannot infer a type from [], and ROS YAML cannot write an empty list either
            # (it arrives unset): declare by type, read None back as "empty".
            value = self.declare_parameter(spec.name, Parameter.Type.STRING_ARRAY, descriptor(spec)).value
            if value is None:  # make `ros2 param get` show [] rather than "not set"
                self.set_parameters([Parameter(spec.name, Parameter.Type.STRING_ARRAY, [])])
                return []
            return list(value)
        return self.declare_parameter(spec.name, spec.default, descriptor(spec)).value

    def _parameter_values(self) -> Dict[str, Any]:
        """The current values of the node's parameters (validated again: StartupError)."""
        values = {}
        for spec in params(default_checkpoint()):
            value = self.get_parameter(spec.name).value
            value = list(value or []) if spec.type == ParameterType.PARAMETER_STRING_ARRAY else value
            reason = validate(spec.name, value)
            if reason:
                raise StartupError(f"invalid parameter: {reason}")
            values[spec.name] = value
        return values

    def _validate_parameters(self, parameters: List[Parameter]) -> SetParametersResult:
        names = self.processor.class_names if self.processor is not None else ()
        for p in parameters:
            reason = validate(p.name, p.value, names)
            if reason:
                return SetParametersResult(successful=False, reason=reason)
        return SetParametersResult(successful=True)

    def _apply_parameters(self, parameters: List[Parameter]) -> None:
        changes = {p.name: (list(p.value) if p.name == "classes" else p.value)
                   for p in parameters if p.name in NodeSettings.__dataclass_fields__}
        if changes and self.processor is not None:  # else configure reads them
            self.processor.update_settings(**changes)
            self.get_logger().info(f"parameters updated: {changes}")

    # ----------------------------------------------------------------- the detector
    def _load_detector(self, settings: PipelineSettings) -> DetectorLike:
        """rtm3d_core.inference.pipeline.build_detector, its lines logged; StartupError (one line) on a bad file or
        value."""
        from rtm3d_core.inference.backends import BackendError
        from rtm3d_core.deploy.checkpoint import CheckpointError
        from rtm3d_core.deploy.export import ExportError
        from rtm3d_core.core.precision import PrecisionError

        checkpoint = settings.checkpoint
        if not checkpoint:
            raise StartupError("cannot load checkpoint '': no checkpoint given and no models/rtm3d_demo.pt "
                               "installed; pass --ros-args -p checkpoint:=/path/to/model.pt")
        try:
            detector = build_detector(settings, log=self.get_logger().info)
        except (CheckpointError, ExportError) as exc:
            reason = str(exc)
            for prefix in (f"checkpoint {checkpoint}: ", f"{checkpoint}: "):
                reason = reason[len(prefix):] if reason.startswith(prefix) else reason
            raise StartupError(f"cannot load checkpoint {checkpoint}: {reason}") from None
        except PrecisionError as exc:
            raise StartupError(f"invalid parameter precision: {exc}") from None
        except BackendError as exc:
            raise StartupError(f"invalid parameter backend: {exc}") from None
        self._model_warning = synthetic_only_warning(checkpoint, detector.data_domain) or ""
        if self._model_warning:
            self.get_logger().warning(self._model_warning)
        # Before subscribing: the first camera frame should not wait for the warm-up.
        self.get_logger().info(f"model warmed up in {detector.warm_up():.0f} ms")
        return detector

    def _make_processor(self, detector: Optional[DetectorLike], values: Dict[str, Any]) -> None:
        """Load the checkpoint (unless ``detector`` is given) and build the FrameProcessor: StartupError."""
        try:
            settings = PipelineSettings.from_values(values)
        except ValueError as exc:
            raise StartupError(f"invalid parameter: {exc}") from None
        # "" (e.g. from config/rtm3d.yaml) means the demo model, so the YAML need not know its path.
        settings = replace(settings, checkpoint=settings.checkpoint or default_checkpoint())
        self._checkpoint = settings.checkpoint
        self._loaded = detector is None
        if detector is None:
            detector = self._load_detector(settings)
        else:  # injected (tests, benchmarks): the same settings still apply
            for line in detector.configure(settings):
                self.get_logger().info(line)
        try:
            self.processor = FrameProcessor(detector, settings, self.stats)
        except ValueError as exc:
            raise StartupError(f"invalid parameter: {exc}") from None
        self._hardware_id = detector.device_description
        self._diag_name = f"{self.get_fully_qualified_name()}: detector"

    # ----------------------------------------------------------------- topics
    def _create_outputs(self, create: Callable[..., Any]) -> None:
        """The output publishers, made by ``create`` (create_publisher or create_lifecycle_publisher);
        /diagnostics is always a plain publisher: a managed node reports while inactive too."""
        overrides = QoSOverridingOptions.with_default_policies()
        self.pub_detections = create(Detection3DArray, "detections", OUTPUT_QOS, qos_overriding_options=overrides)
        self.pub_detections_2d = create(Detection2DArray, "detections_2d", OUTPUT_QOS,
                                        qos_overriding_options=overrides)
        self.pub_markers = create(MarkerArray, "markers", OUTPUT_QOS, qos_overriding_options=overrides)
        self.pub_debug = create(Image, "debug_image", OUTPUT_QOS, qos_overriding_options=overrides)
        self.pub_tracks = create(Detection3DArray, "tracks", OUTPUT_QOS, qos_overriding_options=overrides)
        self.pub_tracked_objects = create(TrackedObject3DArray, "tracked_objects", OUTPUT_QOS,
                                          qos_overriding_options=overrides)
        self.pub_track_markers = create(MarkerArray, "track_markers", OUTPUT_QOS, qos_overriding_options=overrides)
        self.pub_diagnostics = self.create_publisher(DiagnosticArray, "/diagnostics", QoSProfile(depth=10))

    def _outputs(self) -> List[Any]:
        """The publishers ``create`` made in ``_create_outputs`` (not /diagnostics)."""
        return [self.pub_detections, self.pub_detections_2d, self.pub_markers, self.pub_debug, self.pub_tracks,
                self.pub_tracked_objects, self.pub_track_markers]

    def _image_topic(self, compressed: bool) -> Tuple[str, type]:
        if compressed:
            # image_transport's convention: the compressed topic is the (remapped) base topic +
            # "/compressed", so `image:=image_rect` also moves the compressed subscription.
            return self.resolve_topic_name("image") + "/compressed", CompressedImage
        return "image", Image

    def _subscribe(self, compressed: bool) -> None:
        """The image and CameraInfo subscriptions (and the InputMonitor watching the image one)."""
        # CameraInfo on its own group so a slow handler cannot delay the image callback under a
        # MultiThreadedExecutor; the heavy work is on the worker thread anyway.
        overrides = QoSOverridingOptions.with_default_policies()
        topic, msg_type = self._image_topic(compressed)
        self.input_monitor = InputMonitor(self.resolve_topic_name(topic))
        self._camera_info_throttle = LogThrottle(THROTTLE_S)
        with _qos_override_errors(self.resolve_topic_name(topic)):
            self.sub_image = self._subscribe_image(msg_type, topic, MutuallyExclusiveCallbackGroup(), overrides)
        with _qos_override_errors(self.resolve_topic_name("camera_info")):
            self.sub_camera_info = self.create_subscription(
                CameraInfo, "camera_info", self._on_camera_info, qos_profile_sensor_data,
                callback_group=MutuallyExclusiveCallbackGroup(), qos_overriding_options=overrides)
        odom_topic = self.processor.settings.odom_topic
        if odom_topic:
            self._odometry_throttle = LogThrottle(THROTTLE_S)
            with _qos_override_errors(self.resolve_topic_name(odom_topic)):
                self.sub_odometry = self.create_subscription(
                    Odometry, odom_topic, self._on_odometry, ODOMETRY_QOS,
                    callback_group=MutuallyExclusiveCallbackGroup(), qos_overriding_options=overrides)

    def _unsubscribe(self) -> None:
        """Undo :meth:`_subscribe` and drop an image waiting in the mailbox."""
        for sub in (self.sub_image, self.sub_camera_info, self.sub_odometry):
            if sub is not None:
                self.destroy_subscription(sub)
        self.sub_image = self.sub_camera_info = self.sub_odometry = None
        with self._cv:
            self._mailbox = None

    def _subscribe_image(self, msg_type: type, topic: str, group: MutuallyExclusiveCallbackGroup,
                         overrides: QoSOverridingOptions) -> Any:
        # The events feed the InputMonitor: they are how the node can tell "nothing published" from
        # "published but lost on the way" and "a publisher we cannot match".
        def subscribe(message_lost: bool) -> Any:
            events = SubscriptionEventCallbacks(
                incompatible_qos=self._on_image_incompatible_qos,
                message_lost=self._on_image_lost if message_lost else None)
            return self.create_subscription(msg_type, topic, self._on_image, qos_profile_sensor_data,
                                            callback_group=group, qos_overriding_options=overrides,
                                            event_callbacks=events)

        try:
            return subscribe(message_lost=True)
        except UnsupportedEventTypeError:  # an RMW without the message-lost event: starvation still shows
            return subscribe(message_lost=False)

    # ----------------------------------------------------------------- worker and diagnostics
    def _start_processing(self) -> None:
        """The worker thread and the ~1 Hz diagnostics timer."""
        self._last_snapshot = self.stats.snapshot()
        # Steady time, not the node clock: under use_sim_time a ROS-time timer stops whenever /clock
        # does (before a bag starts, after it ends, while it is paused), and a silent /diagnostics
        # is exactly when the starvation diagnosis is needed. The stamps still follow the node clock.
        self._diag_timer = self.create_timer(DIAGNOSTICS_PERIOD_S, self._publish_diagnostics,
                                             callback_group=MutuallyExclusiveCallbackGroup(),
                                             clock=Clock(clock_type=ClockType.STEADY_TIME))
        with self._cv:
            self._stop = False
        self._worker = threading.Thread(target=self._run_worker, name="rtm3d-worker", daemon=True)
        self._worker.start()

    def _stop_processing(self) -> None:
        if self._diag_timer is not None:
            self.destroy_timer(self._diag_timer)
            self._diag_timer = None
        if self._worker is not None:
            with self._cv:
                self._stop = True
                self._cv.notify_all()
            # A frame in flight finishes first (a network call cannot be interrupted); do not hang.
            self._worker.join(timeout=5.0)
            self._worker = None

    def _log_ready(self, compressed: bool) -> None:
        detector = self.processor.detector
        cfg = detector.config
        source = self._checkpoint if self._loaded else f"(injected {type(detector).__name__})"
        model = f"{source} ({cfg.model.backbone}, input {cfg.model.input_size[0]}x{cfg.model.input_size[1]})"
        s = self.processor.settings
        outputs = ", ".join(p.topic_name for p in self._outputs() + [self.pub_diagnostics])
        topic, msg_type = self._image_topic(compressed)
        odometry = f", {self.sub_odometry.topic_name} (Odometry)" if self.sub_odometry is not None else ""
        self.get_logger().info(
            f"rtm3d ready: model {model} on {self._hardware_id}, classes {list(self.processor.class_names)}; "
            f"subscribed {self.resolve_topic_name(topic)} ({msg_type.__name__}){odometry} and "
            f"{self.resolve_topic_name('camera_info')}; publishing {outputs}; score_threshold "
            f"{self.processor.decode_settings(s).center_threshold:g}, "
            f"max_detections {s.max_detections}, classes filter {list(s.classes) or 'all'}")

    # ----------------------------------------------------------------- callbacks
    def _on_image(self, msg: ImageMsg) -> None:
        arrival = time.monotonic()
        self.stats.count("received")
        self.input_monitor.on_image(arrival)
        with self._cv:
            if self._mailbox is not None:
                self.stats.count("dropped")  # the worker is busy: the older frame is stale now
            self._mailbox = (msg, arrival)
            self._cv.notify()

    def _on_image_lost(self, info: Any) -> None:
        self.input_monitor.on_message_lost(int(info.total_count), time.monotonic())

    def _on_image_incompatible_qos(self, info: Any) -> None:
        # Replaces rclpy's default warning for this event: the monitor's line also says the fix.
        self.input_monitor.on_incompatible_qos(int(info.total_count), qos_policy_name_from_kind(info.last_policy_kind),
                                               time.monotonic())

    def _on_camera_info(self, msg: CameraInfo) -> None:
        check = self.processor.check_camera_info(msg)
        now = time.monotonic()
        # Throttled per kind of problem, not per call site (see LogThrottle).
        if check.rejected is not None and self._camera_info_throttle.ready("rejected:" + check.rejected.kind, now):
            self.get_logger().error(check.rejected.message)
        for warning in check.warnings:
            if not warning.repeat:
                if warning.message not in self._logged_once:
                    if len(self._logged_once) >= 64:  # a P that changes every frame: do not grow forever
                        self._logged_once.clear()
                    self._logged_once.add(warning.message)
                    self.get_logger().warning(warning.message)
            elif self._camera_info_throttle.ready("implausible:" + warning.kind, now):
                self.get_logger().warning(warning.message)
        distortion = [float(v) for v in msg.d]
        if any(v != 0.0 for v in distortion) and "distortion" not in self._logged_once:
            # Normal for image_rect (its CameraInfo keeps the raw camera's D), wrong for a raw image:
            # say once which one the node assumes; not a /diagnostics warning.
            self._logged_once.add("distortion")
            self.get_logger().warning(
                f"CameraInfo has non-zero distortion ({msg.distortion_model} {[round(v, 4) for v in distortion[:5]]}): "
                f"the node uses P and expects rectified images (image_rect); raw images give boxes off by the "
                f"lens distortion")

    def _on_odometry(self, msg: Odometry) -> None:
        reason = self.processor.on_odometry(msg)
        if reason is not None and self._odometry_throttle.ready("rejected", time.monotonic()):
            self.get_logger().error(reason)

    def _run_worker(self) -> None:
        while True:
            with self._cv:
                while self._mailbox is None and not self._stop:
                    self._cv.wait()
                if self._stop:
                    return
                msg, arrival = self._mailbox
                self._mailbox = None
            try:
                self._process(msg, arrival)
            except Exception as exc:  # noqa: BLE001 -- the worker must outlive any one frame
                if self._stop or not self.context.ok():
                    return  # shutting down: publishers are gone
                self.stats.error(None, f"{type(exc).__name__}: {exc}")
                self.get_logger().error(f"frame failed: {type(exc).__name__}: {exc}",
                                        throttle_duration_sec=THROTTLE_S)

    def _process(self, msg: ImageMsg, arrival: float) -> None:
        # Lazy outputs: what nobody subscribes to is not built (rosbag record and rviz subscribe).
        want_debug = self.processor.settings.publish_debug_image and self.pub_debug.get_subscription_count() > 0
        result = self.processor.process(msg, debug_image=want_debug,
                                        detections_2d=self.pub_detections_2d.get_subscription_count() > 0,
                                        markers=self.pub_markers.get_subscription_count() > 0,
                                        track_markers=self.pub_track_markers.get_subscription_count() > 0)
        if isinstance(result, Skip):
            self._log_skip(result)
            return
        if result.tracks is not None and self.stats.ego_problem:  # odometry expected, missing or stale
            self.get_logger().warning(self.stats.ego_problem, throttle_duration_sec=THROTTLE_S)
        self._publish(result)
        published = time.monotonic()
        stamp = Time.from_msg(msg.header.stamp, clock_type=self.get_clock().clock_type)
        stamp_age_ms = (self.get_clock().now() - stamp).nanoseconds / 1e6 if msg.header.stamp.sec or \
            msg.header.stamp.nanosec else None
        self.stats.frame_done((published - arrival) * 1e3, result.timings["total"], stamp_age_ms)

    def _publish(self, result: FrameResult) -> None:
        self.pub_detections.publish(result.detections_3d)
        if result.detections_2d is not None:
            self.pub_detections_2d.publish(result.detections_2d)
        if result.markers is not None:
            self.pub_markers.publish(result.markers)
        if result.debug_image is not None:
            self.pub_debug.publish(result.debug_image)
        if result.tracks is not None:
            self.pub_tracks.publish(result.tracks)
        if result.tracked_objects is not None:
            self.pub_tracked_objects.publish(result.tracked_objects)
        if result.track_markers is not None:
            self.pub_track_markers.publish(result.track_markers)

    def _log_skip(self, skip: Skip) -> None:
        log = self.get_logger()
        # One call site per reason: rclpy throttles per call site, so each problem gets its own line.
        if skip.reason is SkipReason.NO_CAMERA_INFO:
            log.warning(f"no CameraInfo yet on {self.resolve_topic_name('camera_info')}: skipping images",
                        throttle_duration_sec=THROTTLE_S)
        elif skip.reason is SkipReason.SIZE_MISMATCH:
            log.error(f"rejected image: {skip.detail}", throttle_duration_sec=THROTTLE_S)
        elif skip.reason is SkipReason.BAD_IMAGE:
            log.error(f"rejected image: {skip.detail}", throttle_duration_sec=THROTTLE_S)
        else:
            log.error(skip.detail, throttle_duration_sec=THROTTLE_S)

    def _publish_diagnostics(self) -> None:
        if self.processor is None:  # a lifecycle node being cleaned up
            return
        sub_image = self.sub_image
        now = self.stats.snapshot()
        health = None
        if sub_image is not None:  # not an inactive lifecycle node: check the input
            health = self.input_monitor.check(time.monotonic(), sub_image.get_publisher_count(),
                                              self.processor.image_size)
            for report in health.to_log:  # the monitor throttles: the onset, then every 30 s while it lasts
                self.get_logger().warning(report.message)
        detector = self.processor.detector
        status = diagnostic_status(now, self._last_snapshot, self._diag_name, self._hardware_id,
                                   detector.precision_description, input_health=health,
                                   backend=detector.backend_description, inactive=sub_image is None,
                                   model_warning=self._model_warning)
        self._last_snapshot = now
        msg = DiagnosticArray()
        msg.header.stamp = self.get_clock().now().to_msg()  # node clock: follows use_sim_time
        msg.status.append(status)
        self.pub_diagnostics.publish(msg)


class Rtm3dNode(DetectionNodeMixin, Node):
    """``detector`` may be passed in (tests, benchmarks); otherwise the checkpoint parameter is loaded.
    Everything is set up in the constructor: a bad parameter or checkpoint raises StartupError."""

    def __init__(self, detector: Optional[DetectorLike] = None, **node_kwargs: Any) -> None:
        super().__init__(NODE_NAME, **node_kwargs)
        self._init_wiring()
        try:
            values = self._declare_parameters()
            self._make_processor(detector, values)
            self._create_outputs(self.create_publisher)
            self._subscribe(bool(values["compressed"]))
            self.add_on_set_parameters_callback(self._validate_parameters)
            self.add_post_set_parameters_callback(self._apply_parameters)
            self._start_processing()
            self._log_ready(bool(values["compressed"]))
        except BaseException:
            self._stop_processing()
            super().destroy_node()  # nothing half-built lingers in the context
            raise

    def destroy_node(self) -> None:
        self._stop_processing()
        super().destroy_node()


@contextlib.contextmanager
def _qos_override_errors(topic: str):
    """A malformed ``qos_overrides.<topic>.subscription.<policy>`` parameter (rclpy raises a bare
    RuntimeError naming only the policy, from inside create_subscription) as one StartupError line
    naming the parameter, its value and the values it takes."""
    try:
        yield
    except (RuntimeError, ValueError, TypeError, ParameterException) as exc:
        text = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        found = re.match(r"Unexpected QoS override for policy `(\w+)`: `(.*)`", text)
        if found is None:
            raise StartupError(f"cannot subscribe to {topic}: {type(exc).__name__}: {text} (check its "
                               f"qos_overrides.{topic}.subscription.* parameters)") from None
        policy, value = found.groups()
        enum = getattr(rclpy.qos, f"{policy.capitalize()}Policy", None)
        allowed = ", ".join(m.name.lower() for m in enum if m.name != "UNKNOWN") if enum is not None else "?"
        raise StartupError(f"invalid parameter qos_overrides.{topic}.subscription.{policy}: {value!r} "
                           f"(allowed: {allowed})") from None


def run_node(make: Callable[[], Node], args: Optional[List[str]] = None,
             start: Callable[[Any], bool] = lambda node: True) -> int:
    """rclpy.init, ``make()`` the node, ``start(node)`` (False: exit 1, the reason already logged), spin
    until Ctrl-C / launch shutdown; a StartupError is one line and exit status 1. Both nodes' main."""
    try:
        rclpy.init(args=args)
    except Exception as exc:  # noqa: BLE001 -- e.g. malformed --ros-args: one line, not a traceback
        print(f"[{NODE_NAME}] cannot start: {exc}", file=sys.stderr)
        return 2
    node: Optional[Node] = None
    status = 0
    try:
        # The worker thread does the heavy lifting; a single-threaded executor is enough for the
        # light callbacks and cheaper than rclpy's MultiThreadedExecutor. Made before the node: a
        # Ctrl-C just after "rtm3d ready" must not land in its constructor (rclpy's __del__ of a
        # half-built executor prints a traceback at exit).
        executor = SingleThreadedExecutor()
        node = make()
        if not start(node):
            return 1
        executor.add_node(node)
        executor.spin()
    except StartupError as exc:
        print(f"[{NODE_NAME}] {exc}", file=sys.stderr)
        status = 1
    except (KeyboardInterrupt, ExternalShutdownException):
        pass  # Ctrl-C / ros2 launch shutdown: a normal exit
    except _rclpy.RCLError:
        # rclpy's SIGINT handler shut the context down between two of the executor's waits (seen
        # under load): a normal exit too; with the context still up it is a real error
        if rclpy.ok():
            raise
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return status


def main(args: Optional[List[str]] = None) -> int:
    """Entry point of ``rtm3d_node`` / ``ros2 run rtm3d_ros rtm3d_node``; returns the exit status."""
    return run_node(Rtm3dNode, args)


if __name__ == "__main__":
    sys.exit(main())
