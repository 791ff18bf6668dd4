"""``rtm3d_lifecycle_node``: the rtm3d node as a managed (lifecycle) node.

Same name (``rtm3d``), parameters, topics and per-frame code as ``rtm3d_node`` (the shared wiring is
rtm3d_ros.node.DetectionNodeMixin, the per-frame logic rtm3d_ros.frame_processor.FrameProcessor);
what differs is when things happen:

    unconfigured  parameters declared; nothing loaded
    configure     validates the parameters, loads the checkpoint and warms the model up, creates the
                  (lifecycle) publishers, the worker thread and the diagnostics timer (/diagnostics
                  is published from here on, inactive or active: "inactive" at level OK while the
                  node is not subscribed). A bad parameter
                  or checkpoint fails the transition: one line logged, the node stays unconfigured
                  (fix the parameter file and configure again after a restart, or try another call)
    activate      subscribes to image and camera_info, enables the publishers
    deactivate    unsubscribes (an image waiting is dropped, a frame in flight is not published),
                  keeps the model loaded: activate again is instant
    cleanup       frees the model, publishers and worker: back to unconfigured
    shutdown      from any state: everything freed

``autostart:=true`` walks unconfigured -> inactive -> active by itself at start (for launch files
without a lifecycle manager); a failed configure then exits like rtm3d_node (one line, status 1).

    ros2 run rtm3d_ros rtm3d_lifecycle_node
    ros2 lifecycle set /rtm3d configure && ros2 lifecycle set /rtm3d activate
"""
from __future__ import annotations

import gc
import sys
from typing import Any, List, Optional

from lifecycle_msgs.msg import Transition
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.lifecycle import LifecycleNode, LifecycleState, TransitionCallbackReturn

from .frame_processor import DetectorLike
from .node import NODE_NAME, DetectionNodeMixin, StartupError, run_node
from .params import LIFECYCLE_PARAMS

__all__ = ["Rtm3dLifecycleNode", "main"]

RCLError = _rclpy.RCLError
# lifecycle_msgs/Transition ids -> the names `ros2 lifecycle set` takes, for the refusal's line.
_TRANSITION_NAMES = {getattr(Transition, k): k[len("TRANSITION_"):].lower() for k in dir(Transition)
                     if k.startswith("TRANSITION_") and isinstance(getattr(Transition, k), int)}


class Rtm3dLifecycleNode(DetectionNodeMixin, LifecycleNode):
    """``detector`` may be passed in (tests): configure then uses it instead of loading the checkpoint
    (and cleanup forgets it)."""

    def __init__(self, detector: Optional[DetectorLike] = None, **node_kwargs: Any) -> None:
        super().__init__(NODE_NAME, **node_kwargs)
        self._init_wiring()
        self._injected = detector
        self._publishers_made = False
        self.last_error = ""  # why the last configure failed
        try:
            # Types and ranges are checked here (rclpy refuses a wrong type at declaration); configure
            # checks the values again, since it is where the lifecycle reports problems.
            self._declare_parameters(check=False)
            self.autostart = bool(self._declare_parameters(LIFECYCLE_PARAMS)["autostart"])
        except BaseException:
            super().destroy_node()
            raise
        self.add_on_set_parameters_callback(self._validate_parameters)
        self.add_post_set_parameters_callback(self._apply_parameters)
        # rclpy 7.1.6's ChangeState handler raises RCLError for a transition the current state does not
        # have (activate while unconfigured, a mistyped `ros2 lifecycle set`), out of the executor's
        # spin: the process died. Answer such a request `success: false` instead, state unchanged,
        # with one line saying why.
        service = getattr(self, "_service_change_state", None)
        if service is not None:
            self._rclpy_change_state = service.callback
            service.callback = self._on_change_state

    def _on_change_state(self, request, response):
        """ChangeState: rclpy's handler for a transition the current state has, else ``success: false``."""
        available = {int(t[0]): str(t[1]) for t in self._state_machine.available_transitions}
        wanted, label = int(request.transition.id), str(request.transition.label)
        if (label not in available.values()) if label else (wanted not in available):
            state = self._state_machine.current_state[1]
            asked = label or _TRANSITION_NAMES.get(wanted, f"id {wanted}")
            offered = ", ".join(f"{name} ({tid})" for tid, name in sorted(available.items()))
            self.get_logger().error(f"transition {asked!r} is not possible from state {state!r} (available: "
                                    f"{offered}); state unchanged")
            response.success = False
            return response
        try:
            return self._rclpy_change_state(request, response)
        except RCLError as exc:  # anything else rclpy's handler refuses: the same answer, not a crash
            self.get_logger().error(f"transition {label or wanted!r} refused: {str(exc).splitlines()[0]}")
            response.success = False
            return response

    # ----------------------------------------------------------------- transitions
    def on_configure(self, state: LifecycleState) -> TransitionCallbackReturn:
        try:
            values = self._parameter_values()
            self._make_processor(self._injected, values)
        except StartupError as exc:
            self.last_error = str(exc)
            self.get_logger().error(f"configure failed: {exc}")
            self._free()
            return TransitionCallbackReturn.FAILURE
        self._compressed = bool(values["compressed"])
        self._create_outputs(self.create_lifecycle_publisher)
        self._publishers_made = True
        self._start_processing()
        self.get_logger().info("configured: model loaded; activate to subscribe")
        return TransitionCallbackReturn.SUCCESS

    def on_activate(self, state: LifecycleState) -> TransitionCallbackReturn:
        try:
            self._subscribe(self._compressed)
        except StartupError as exc:  # e.g. a malformed qos_overrides parameter: stay inactive, model kept
            self._unsubscribe()
            self.last_error = str(exc)
            self.get_logger().error(f"activate failed: {exc}")
            return TransitionCallbackReturn.FAILURE
        result = super().on_activate(state)  # enables the lifecycle publishers
        self._log_ready(self._compressed)
        return result

    def on_deactivate(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._unsubscribe()
        result = super().on_deactivate(state)
        self.get_logger().info("deactivated: not subscribed; the model stays loaded")
        return result

    def on_cleanup(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._free()
        self.get_logger().info("cleaned up: model freed")
        return TransitionCallbackReturn.SUCCESS

    def on_shutdown(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._free()
        return TransitionCallbackReturn.SUCCESS

    def on_error(self, state: LifecycleState) -> TransitionCallbackReturn:
        self.get_logger().error(f"error while in {state.label}: freeing everything")
        self._free()
        return TransitionCallbackReturn.SUCCESS  # -> unconfigured, ready to configure again

    def _free(self) -> None:
        """Whatever configure and activate made, in reverse order (safe to call in any state)."""
        self._unsubscribe()
        self._stop_processing()
        if self._publishers_made:
            for pub in self._outputs():
                self.destroy_lifecycle_publisher(pub)
            self.destroy_publisher(self.pub_diagnostics)
            self._publishers_made = False
        if self.processor is not None:
            self.processor = None
            gc.collect()  # the network's tensors go now, not at some later collection

    def start(self) -> bool:
        """``autostart``: configure and activate. False when configure failed (its reason is logged, one
        line) or activate did."""
        if not self.autostart:
            return True
        if self.trigger_configure() != TransitionCallbackReturn.SUCCESS:
            return False
        if self.trigger_activate() != TransitionCallbackReturn.SUCCESS:
            self.get_logger().error("autostart: activate failed")
            return False
        return True

    def destroy_node(self) -> None:
        self._free()
        super().destroy_node()


def main(args: Optional[List[str]] = None) -> int:
    """Entry point of ``rtm3d_lifecycle_node`` / ``ros2 run rtm3d_ros rtm3d_lifecycle_node``."""
    return run_node(Rtm3dLifecycleNode, args, start=lambda node: node.start())


if __name__ == "__main__":
    sys.exit(main())
