"""rtm3d_lifecycle_node over real rclpy + Fast DDS: transitions through lifecycle_msgs ChangeState /
GetState, detections only while active, a failing configure leaves the node unconfigured.

A private ROS context on a domain id apart from test_node_dds' neighbour and a per-pid namespace, so
parallel runs by other people on this machine do not see each other's topics.
"""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Dict, List

import numpy as np
import pytest
from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray
from lifecycle_msgs.msg import Transition
from lifecycle_msgs.srv import ChangeState, GetState
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile, qos_profile_sensor_data
from sensor_msgs.msg import CameraInfo, Image
from std_msgs.msg import Header
from vision_msgs.msg import Detection3DArray

from msg_adapters import bgr_to_image_msg, projection_to_camera_info
from rtm3d_ros.lifecycle_node import Rtm3dLifecycleNode
from conftest import dds_domain, ros_env

pytestmark = pytest.mark.dds

W, H = 320, 96
DOMAIN_ID = dds_domain("lifecycle")
NAMESPACE = f"/lifecycle_{os.getpid()}"
NODE_SCRIPT = Path(sys.executable).with_name("rtm3d_lifecycle_node")
RELIABLE = QoSProfile(depth=100)


def _ros_env() -> Dict[str, str]:
    return ros_env(DOMAIN_ID)


class Manager:
    """A lifecycle manager + camera + recorder node, talking to the node under test over DDS only."""

    def __init__(self, ctx: Context, namespace: str, node_name: str = "rtm3d", spin_node=None) -> None:
        self.peer = Node("manager_camera_recorder", context=ctx, namespace=namespace)
        self.change = self.peer.create_client(ChangeState, f"{node_name}/change_state")
        self.get = self.peer.create_client(GetState, f"{node_name}/get_state")
        self.pub_image = self.peer.create_publisher(Image, "image_rect", qos_profile_sensor_data)
        self.pub_info = self.peer.create_publisher(CameraInfo, "camera_info", qos_profile_sensor_data)
        self.lock = threading.Lock()
        self.detections: List[Detection3DArray] = []
        self.peer.create_subscription(Detection3DArray, "detections", self._on_detections, RELIABLE)
        self.diagnostics: List[str] = []  # the node's status messages, in order
        self.peer.create_subscription(DiagnosticArray, "/diagnostics", self._on_diagnostics, QoSProfile(depth=10))
        # The node's own executor (rtm3d_ros.node.main); rclpy's MultiThreadedExecutor can starve its worker
        # on a 2-core machine (test_tracking_bag_dds.py).
        self.executor = SingleThreadedExecutor(context=ctx)
        self.executor.add_node(self.peer)
        self.spun = spin_node
        if spin_node is not None:
            self.executor.add_node(spin_node)
        self.thread = threading.Thread(target=self.executor.spin, daemon=True)
        self.thread.start()
        self.pixels = np.random.default_rng(0).integers(0, 255, (H, W, 3), dtype=np.uint8)
        self.sent = 0

    def close(self) -> None:
        self.executor.shutdown(timeout_sec=5.0)
        self.thread.join(timeout=5.0)
        if self.spun is not None:
            self.spun.destroy_node()
        self.peer.destroy_node()

    def _on_detections(self, msg: Detection3DArray) -> None:
        with self.lock:
            self.detections.append(msg)

    def count(self) -> int:
        with self.lock:
            return len(self.detections)

    def _on_diagnostics(self, msg: DiagnosticArray) -> None:
        with self.lock:
            self.diagnostics += [s.message for s in msg.status if s.name.endswith("rtm3d: detector")]

    def last_diagnostic(self) -> str:
        with self.lock:
            return self.diagnostics[-1] if self.diagnostics else ""

    def _call(self, client, request, timeout: float = 60.0):
        assert client.wait_for_service(timeout_sec=20.0), f"{client.srv_name} not available"
        future = client.call_async(request)
        end = time.monotonic() + timeout
        while not future.done() and time.monotonic() < end:
            time.sleep(0.02)
        assert future.done(), f"{client.srv_name} did not answer in {timeout} s"
        return future.result()

    def transition(self, transition_id: int) -> bool:
        return self._call(self.change, ChangeState.Request(transition=Transition(id=transition_id))).success

    def state(self) -> str:
        return self._call(self.get, GetState.Request()).current_state.label

    def send_frames(self, P: np.ndarray, n: int, period: float = 0.1) -> None:
        for _ in range(n):
            self.sent += 1
            header = Header(stamp=Time(sec=1000, nanosec=self.sent), frame_id="cam")
            self.pub_info.publish(projection_to_camera_info(P, W, H, header))
            self.pub_image.publish(bgr_to_image_msg(self.pixels, header))
            time.sleep(period)

    def wait_for(self, predicate, timeout: float) -> bool:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if predicate():
                return True
            time.sleep(0.02)
        return predicate()


def test_transitions_gate_detections(context, tiny_checkpoint, P2):
    node = Rtm3dLifecycleNode(context=context, namespace=NAMESPACE, cli_args=["--ros-args", "-r", "image:=image_rect"],
                              parameter_overrides=[Parameter("checkpoint", value=str(tiny_checkpoint)),
                                                   Parameter("score_threshold", value=0.0),
                                                   Parameter("max_detections", value=5)])
    m = Manager(context, NAMESPACE, spin_node=node)
    try:
        assert m.state() == "unconfigured" and node.processor is None
        m.send_frames(P2, 5)
        assert m.count() == 0

        assert m.transition(Transition.TRANSITION_CONFIGURE)
        assert m.state() == "inactive"
        assert node.processor is not None  # loaded and warmed up at configure
        assert m.wait_for(lambda: m.peer.count_publishers(f"{NAMESPACE}/detections") == 1, 10.0)
        assert m.pub_image.get_subscription_count() == 0  # inactive: not subscribed
        m.send_frames(P2, 5)
        assert m.count() == 0
        # /diagnostics reports the inactive state (a plain publisher: not gated by the lifecycle)
        assert m.wait_for(lambda: m.last_diagnostic().startswith("inactive"), 10.0), m.diagnostics

        assert m.transition(Transition.TRANSITION_ACTIVATE)
        assert m.state() == "active"
        assert m.wait_for(lambda: m.pub_image.get_subscription_count() > 0 and m.pub_info.get_subscription_count() > 0,
                          10.0)
        m.send_frames(P2, 10)
        assert m.wait_for(lambda: m.count() >= 3, 15.0), f"only {m.count()} detection arrays while active"
        assert m.wait_for(lambda: not m.last_diagnostic().startswith("inactive"), 10.0), m.diagnostics
        assert all(0 < len(d.detections) <= 5 for d in m.detections)

        assert m.transition(Transition.TRANSITION_DEACTIVATE)
        assert m.state() == "inactive"
        loaded = node.processor
        assert loaded is not None  # deactivate keeps the model
        time.sleep(0.5)  # whatever was already on the wire has landed
        before = m.count()
        m.send_frames(P2, 8)
        time.sleep(0.5)
        assert m.count() == before, "detections published while inactive"

        # activate again: the same model, detections again
        assert m.transition(Transition.TRANSITION_ACTIVATE)
        assert node.processor is loaded
        assert m.wait_for(lambda: m.pub_image.get_subscription_count() > 0, 10.0)
        again = m.count()
        m.send_frames(P2, 8)
        assert m.wait_for(lambda: m.count() > again, 15.0)

        assert m.transition(Transition.TRANSITION_DEACTIVATE)
        assert m.transition(Transition.TRANSITION_CLEANUP)
        assert m.state() == "unconfigured" and node.processor is None  # the model is freed
        assert m.wait_for(lambda: m.peer.count_publishers(f"{NAMESPACE}/detections") == 0, 10.0)
        # (An invalid transition, e.g. activate from unconfigured, is not asked: rclpy 7.1.6's service
        # handler raises inside the callback and never answers it.)
        assert m.transition(Transition.TRANSITION_UNCONFIGURED_SHUTDOWN)
        assert m.state() == "finalized"
    finally:
        m.close()


def test_configure_with_a_bad_checkpoint_fails_and_stays_unconfigured(context, tmp_path):
    missing = tmp_path / "missing.pt"
    ns = NAMESPACE + "_bad"
    node = Rtm3dLifecycleNode(context=context, namespace=ns,
                              parameter_overrides=[Parameter("checkpoint", value=str(missing))])
    m = Manager(context, ns, spin_node=node)
    try:
        assert not m.transition(Transition.TRANSITION_CONFIGURE)
        assert m.state() == "unconfigured" and node.processor is None
        assert str(missing) in node.last_error and "no such file" in node.last_error
        assert "\n" not in node.last_error
        # the node is alive: it answers and may be tried again (same result) or shut down
        assert not m.transition(Transition.TRANSITION_CONFIGURE)
        assert m.transition(Transition.TRANSITION_UNCONFIGURED_SHUTDOWN)
        assert m.state() == "finalized"
    finally:
        m.close()


@pytest.mark.skipif(not NODE_SCRIPT.exists(), reason="rtm3d_lifecycle_node not installed (pip install -e .)")
def test_console_script_autostart(context, tiny_checkpoint, tmp_path, P2):
    """The installed script with autostart:=true walks to active by itself; with a bad checkpoint it exits
    non-zero with one line naming the file."""
    missing = tmp_path / "nope.pt"
    bad = subprocess.run([str(NODE_SCRIPT), "--ros-args", "-r", f"__ns:={NAMESPACE}_auto_bad",
                          "-p", f"checkpoint:={missing}", "-p", "autostart:=true"],
                         env=_ros_env(), capture_output=True, text=True, timeout=120)
    assert bad.returncode == 1
    assert len(bad.stderr.strip().splitlines()) == 1 and str(missing) in bad.stderr

    ns = NAMESPACE + "_auto"
    proc = subprocess.Popen([str(NODE_SCRIPT), "--ros-args", "-r", f"__ns:={ns}", "-r", "image:=image_rect",
                             "-p", f"checkpoint:={tiny_checkpoint}", "-p", "autostart:=true",
                             "-p", "score_threshold:=0.0"],
                            env=_ros_env(), stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    m = Manager(context, ns)
    try:
        assert m.wait_for(lambda: m.pub_image.get_subscription_count() > 0, 60.0), "never subscribed"
        assert m.state() == "active"
        m.send_frames(P2, 10)
        assert m.wait_for(lambda: m.count() >= 1, 15.0)
    finally:
        m.close()
        proc.send_signal(signal.SIGINT)
        out, _ = proc.communicate(timeout=30)
    assert proc.returncode == 0, out[-2000:]


@pytest.mark.parametrize("override, reason", [
    (Parameter("device", value="gpu"), "device must be"),
    (Parameter("precision", value="fp16"), "invalid parameter precision"),
    (Parameter("backend", value="tensorflow"), "backend must be"),
])
def test_configure_validates_parameters(context, tiny_checkpoint, override, reason):
    """A bad value does not stop the node from starting; configure refuses it with the reason."""
    from rclpy.lifecycle import TransitionCallbackReturn

    node = Rtm3dLifecycleNode(context=context, namespace=NAMESPACE + "_params",
                              parameter_overrides=[Parameter("checkpoint", value=str(tiny_checkpoint)), override])
    try:
        assert node.trigger_configure() == TransitionCallbackReturn.FAILURE
        assert reason in node.last_error and node.processor is None
        assert node._state_machine.current_state[1] == "unconfigured"
    finally:
        node.destroy_node()


def _stop(proc: subprocess.Popen, m: Manager) -> str:
    """Close the manager, Ctrl-C the node process; its output (it must exit cleanly)."""
    m.close()
    proc.send_signal(signal.SIGINT)
    out, _ = proc.communicate(timeout=30)
    assert proc.returncode == 0, out[-3000:]
    return out


@pytest.mark.skipif(not NODE_SCRIPT.exists(), reason="rtm3d_lifecycle_node not installed (pip install -e .)")
def test_a_transition_the_state_lacks_is_refused_and_the_node_lives(context, tiny_checkpoint):
    """activate while unconfigured, deactivate while inactive, cleanup while active: each answered
    success false with one line saying why, the state unchanged, the process alive (rclpy's own
    handler raised out of spin and the process exited 1)."""
    ns = NAMESPACE + "_invalid"
    proc = subprocess.Popen([str(NODE_SCRIPT), "--ros-args", "-r", f"__ns:={ns}",
                             "-p", f"checkpoint:={tiny_checkpoint}"],
                            env=_ros_env(), stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    m = Manager(context, ns)
    try:
        assert m.state() == "unconfigured"
        assert not m.transition(Transition.TRANSITION_ACTIVATE)
        assert proc.poll() is None and m.state() == "unconfigured"
        assert m.transition(Transition.TRANSITION_CONFIGURE) and m.state() == "inactive"
        assert not m.transition(Transition.TRANSITION_DEACTIVATE)
        assert m.state() == "inactive"
        assert m.transition(Transition.TRANSITION_ACTIVATE) and m.state() == "active"
        assert not m.transition(Transition.TRANSITION_CLEANUP)
        assert not m.transition(Transition.TRANSITION_UNCONFIGURED_SHUTDOWN)  # the wrong shutdown for active
        assert proc.poll() is None and m.state() == "active"
        assert m.transition(Transition.TRANSITION_DEACTIVATE) and m.state() == "inactive"
    finally:
        out = _stop(proc, m)
    refusals = [line for line in out.splitlines() if "is not possible from state" in line]
    assert len(refusals) == 4, out[-3000:]
    assert "'activate' is not possible from state 'unconfigured'" in refusals[0]
    assert "configure (1)" in refusals[0] and "Traceback" not in out


@pytest.mark.skipif(not NODE_SCRIPT.exists(), reason="rtm3d_lifecycle_node not installed (pip install -e .)")
def test_a_malformed_qos_override_fails_activate_in_one_line_and_keeps_the_model(context, tiny_checkpoint):
    """Today's main failed activate by an exception, freed the model and logged only "error while in
    inactive: freeing everything"."""
    ns = NAMESPACE + "_qos"
    proc = subprocess.Popen([str(NODE_SCRIPT), "--ros-args", "-r", f"__ns:={ns}",
                             "-p", f"checkpoint:={tiny_checkpoint}",
                             "-p", f"qos_overrides.{ns}/image.subscription.reliability:=bogus"],
                            env=_ros_env(), stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    m = Manager(context, ns)
    try:
        assert m.transition(Transition.TRANSITION_CONFIGURE)
        assert not m.transition(Transition.TRANSITION_ACTIVATE)
        assert m.state() == "inactive" and proc.poll() is None
    finally:
        out = _stop(proc, m)
    failed = [line for line in out.splitlines() if "activate failed" in line]
    assert len(failed) == 1 and f"invalid parameter qos_overrides.{ns}/image.subscription.reliability: 'bogus'" \
        in failed[0] and "best_effort" in failed[0], out[-3000:]
    assert "freeing everything" not in out and "Traceback" not in out
