"""``rtm3d-play``: publish a rosbag2 bag over DDS with its recorded timing -- ``ros2 bag play`` for
machines without rosbag2 (the pip-wheel ROS here), so the live path (player -> rtm3d node -> rviz)
can run anywhere rclpy runs.

Messages are published as the **raw CDR bytes** stored in the bag (rclpy's ``Publisher.publish``
takes ``bytes`` and hands them to ``rcl_publish_serialized_message``), so playing costs no
deserialisation and the wire bytes are the recorded ones. Publishers are created with the real
message classes (the type support must match what subscribers expect).

Timing: message ``i`` is published at ``start + (log_time_i - log_time_0) / rate`` of wall time.
``/clock`` (rosgraph_msgs/Clock, best effort depth 1 like ros2 bag play's) carries the bag time,
published every 1/--clock-hz seconds and right before each message, so nodes run with
``use_sim_time:=true`` see bag time.

QoS per topic, as ``ros2 bag play`` adapts to the recorded offers: keep last 10, RELIABLE unless a
recorded publisher offered best effort, TRANSIENT_LOCAL only if every recorded publisher offered it
(``/tf_static``-style latching), else VOLATILE. Reliable is the default even for sensor data:
reliable publishers match both reliable and best-effort (``qos_profile_sensor_data``) subscribers,
best-effort publishers only the latter.

Large messages: Fast DDS's default transports lose most full-size camera images between processes
(see rtm3d_ros/dds_profile.py), and it is the publisher's transport that decides. So the command
line gives this process the package's config/fastdds_large_images.xml (shared memory with 32 MB
segments) before rclpy starts, unless the user set a Fast DDS profile already or passed
``--no-large-data-profile``.
"""
from __future__ import annotations

import argparse
import os
import signal
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Dict, List, Optional, Sequence, Union

from .bags import BagError, BagTopic, list_topics, message_class, ns_to_stamp, open_bag, read_messages
from rtm3d_core.cli.signals import exit_status, interrupt_name, terminate_as_interrupt

from .dds_profile import PROFILE_ENV_VARS, large_data_profile_env

__all__ = ["PlaySummary", "build_parser", "main", "play", "publisher_qos", "use_large_data_profile"]

DEFAULT_DEPTH = 10


@dataclass
class PlaySummary:
    bag: Path
    published: Dict[str, int] = field(default_factory=dict)
    not_played: Dict[str, str] = field(default_factory=dict)  # topic -> why
    clock_messages: int = 0
    loops: int = 0
    seconds: float = 0.0
    interrupted: bool = False
    unacked: List[str] = field(default_factory=list)  # reliable topics whose last messages were not acknowledged
    dds_profile: str = ""  # the Fast DDS profile file this process was given ("" if none)

    def format(self) -> str:
        total = sum(self.published.values())
        lines = [f"rtm3d-play: {self.bag}: published {total} messages on {len(self.published)} topics "
                 f"in {self.seconds:.2f} s ({self.loops} pass{'es' if self.loops != 1 else ''})"
                 + (", interrupted" if self.interrupted else "")]
        lines += [f"  {topic}: {n}" for topic, n in self.published.items()]
        if self.clock_messages:
            lines.append(f"  /clock: {self.clock_messages}")
        lines += [f"  not played: {topic}: {why}" for topic, why in self.not_played.items()]
        lines += [f"  not acknowledged by every subscriber before exit: {topic}" for topic in self.unacked]
        if self.dds_profile:
            lines.append(f"  Fast DDS profile: {self.dds_profile}")
        return "\n".join(lines)


def publisher_qos(topic: BagTopic):
    """The QoS to offer for a recorded topic (rules in the module docstring)."""
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
    from rosbags.interfaces import QosDurability, QosReliability

    offers = topic.qos
    best_effort = any(q.reliability == QosReliability.BEST_EFFORT for q in offers)
    latched = bool(offers) and all(q.durability == QosDurability.TRANSIENT_LOCAL for q in offers)
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=DEFAULT_DEPTH,
                      reliability=ReliabilityPolicy.BEST_EFFORT if best_effort else ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE)


def play(bag: Union[str, Path], rate: float = 1.0, loop: bool = False, topics: Optional[Sequence[str]] = None,
         clock: bool = True, clock_hz: float = 100.0, delay: float = 0.0,
         node_name: str = "rtm3d_play", wait_for_acked: float = 5.0,
         large_data_profile: bool = False) -> PlaySummary:
    """Publish the bag; returns when it has been played (forever with ``loop``) or on Ctrl-C.

    Before exiting, waits up to ``wait_for_acked`` seconds until every reliable subscriber has
    acknowledged what was published: destroying the publishers right after the last ``publish``
    drops whatever DDS has not delivered yet, so the last frames of a bag would be lost on a
    loaded machine (``ros2 bag play --wait-for-all-acked`` exists for the same reason). Fast DDS
    readers acknowledge on the writer's heartbeat (about every 3 s), so this usually takes up to
    3 s; a best-effort or absent subscriber costs nothing. 0 skips it.

    ``large_data_profile`` (the CLI's default) gives this process the package's Fast DDS profile for
    large images (see :func:`use_large_data_profile`) right before rclpy starts; it only takes
    effect if no Fast DDS participant exists in the process yet (Fast DDS reads it once).

    Raises BagError (one line) for an unreadable bag or unknown ``topics``. Uses its own rclpy
    context, so it can run inside a process that has one already (tests).
    """
    import rclpy
    from rclpy.signals import SignalHandlerOptions

    if not rate > 0:
        raise ValueError(f"rate must be > 0, got {rate}")
    bag = Path(bag)
    summary = PlaySummary(bag)
    with open_bag(bag) as reader:
        chosen = _chosen_topics(bag, list_topics(reader), topics)
        if large_data_profile:
            summary.dds_profile = use_large_data_profile()
        context = rclpy.Context()
        # No rclpy signal handlers: Ctrl-C is a plain KeyboardInterrupt in our sleep, handled below.
        rclpy.init(context=context, signal_handler_options=SignalHandlerOptions.NO)
        node = None
        try:
            node = rclpy.create_node(node_name, context=context)
            publishers = _publishers(node, chosen, summary)
            clock_pub = _clock_publisher(node) if clock else None
            _run(reader, publishers, clock_pub, summary, rate, loop, clock_hz, delay)
            if wait_for_acked > 0:
                summary.unacked = _wait_for_acked(publishers, wait_for_acked)
        except KeyboardInterrupt:
            summary.interrupted = True
        finally:
            if node is not None:
                node.destroy_node()
            context.try_shutdown()
    return summary


def _chosen_topics(bag: Path, available: Dict[str, BagTopic], topics: Optional[Sequence[str]]) -> List[BagTopic]:
    """``topics`` of the bag (all when None); BagError naming the ones it does not have."""
    if not topics:
        return list(available.values())
    unknown = [t for t in topics if t not in available]
    if unknown:
        listing = ", ".join(t.describe() for t in available.values()) or "none"
        raise BagError(bag, f"no topic {', '.join(unknown)} in the bag; topics: {listing}")
    return [available[t] for t in topics]


def _publishers(node, chosen: Sequence[BagTopic], summary: PlaySummary) -> Dict[str, object]:
    """topic -> publisher with the recorded QoS; a type without a message class is listed as not played."""
    publishers = {}
    for t in chosen:
        try:
            cls = message_class(t.msgtype)
        except LookupError as err:
            summary.not_played[t.name] = str(err)
            continue
        publishers[t.name] = node.create_publisher(cls, t.name, publisher_qos(t))
        summary.published[t.name] = 0
    return publishers


def _clock_publisher(node):
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from rosgraph_msgs.msg import Clock

    return node.create_publisher(Clock, "/clock", QoSProfile(depth=1, reliability=ReliabilityPolicy.BEST_EFFORT))


def use_large_data_profile() -> str:
    """Point Fast DDS at the large-image profile for this process unless the user chose a profile
    (then theirs is kept); returns the profile file in effect, "" if none."""
    os.environ.update(large_data_profile_env(os.environ))
    return next((os.environ[v] for v in PROFILE_ENV_VARS if os.environ.get(v)), "")


def _wait_for_acked(publishers: Dict[str, object], timeout: float) -> List[str]:
    """Topics whose reliable publisher is still waiting for acknowledgements after ``timeout`` s in all."""
    from rclpy.duration import Duration

    deadline = time.monotonic() + timeout
    unacked = []
    for topic, pub in publishers.items():
        left = max(0.0, deadline - time.monotonic())
        if not pub.wait_for_all_acked(Duration(nanoseconds=int(left * 1e9))):
            unacked.append(topic)
    return unacked


def _run(reader, publishers: Dict[str, object], clock_pub, summary: PlaySummary, rate: float, loop: bool,
         clock_hz: float, delay: float) -> None:
    from rosgraph_msgs.msg import Clock

    clock_period = 1.0 / clock_hz if clock_pub is not None and clock_hz > 0 else None

    def publish_clock(bag_ns: int) -> None:
        clock_pub.publish(Clock(clock=ns_to_stamp(bag_ns)))
        summary.clock_messages += 1

    # Discovery takes a moment: without a delay the first messages may go out before any
    # subscriber has matched (same reason ros2 bag play has --delay).
    if delay > 0:
        time.sleep(delay)
    t_start = time.monotonic()
    try:
        while True:
            summary.loops += 1
            first_ns: Optional[int] = None
            pass_start = time.monotonic()
            next_clock = pass_start
            for msg in read_messages(reader, list(publishers)):
                if first_ns is None:
                    first_ns = msg.log_time
                target = pass_start + (msg.log_time - first_ns) / 1e9 / rate
                while True:
                    now = time.monotonic()
                    if clock_period is not None and now >= next_clock:
                        # Bag time now, but never ahead of the message about to go out.
                        publish_clock(min(msg.log_time, first_ns + int((now - pass_start) * rate * 1e9)))
                        next_clock = max(next_clock + clock_period, now)
                    if now >= target:
                        break
                    wake = target if clock_period is None else min(target, next_clock)
                    time.sleep(max(0.0, wake - now))
                if clock_pub is not None:
                    publish_clock(msg.log_time)
                publishers[msg.topic].publish(msg.data)  # raw CDR: rcl_publish_serialized_message
                summary.published[msg.topic] += 1
            if not loop or first_ns is None:
                break
    finally:
        summary.seconds = time.monotonic() - t_start


_DESCRIPTION = """\
Publish a rosbag2 bag (sqlite3 or MCAP) over DDS with its recorded timing, like `ros2 bag play`
(which this machine may not have). Topics and types come from the bag; messages go out as the
recorded CDR bytes. /clock (rosgraph_msgs/msg/Clock) carries bag time for use_sim_time nodes.

QoS: keep last 10; reliable unless the recording offered best effort; transient local only if
every recorded publisher offered it (e.g. /tf_static), else volatile.

Large images: unless FASTRTPS_DEFAULT_PROFILES_FILE / FASTDDS_DEFAULT_PROFILES_FILE is set, the
player uses the package's config/fastdds_large_images.xml (shared memory with 32 MB segments):
Fast DDS's default transports lose most full-size camera images between processes.
"""

_EPILOG = """\
exit status: 0 played, 1 unreadable bag or unknown topic (one line on stderr), 2 bad command
line, 130 interrupted with Ctrl-C (a summary is printed either way).

example (three terminals):
  rtm3d-play bags/synth --loop --rate 0.5
  ros2 run rtm3d_ros rtm3d_node --ros-args -p use_sim_time:=true
  rviz2
"""


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="rtm3d-play", description=_DESCRIPTION, epilog=_EPILOG,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("bag", type=Path, metavar="BAG", help="bag folder (with metadata.yaml)")
    parser.add_argument("--rate", "-r", type=float, default=1.0, help="speed factor (default: 1.0)")
    parser.add_argument("--loop", "-l", action="store_true", help="play again from the start when done")
    parser.add_argument("--topics", nargs="+", metavar="TOPIC", help="play only these topics (default: all)")
    parser.add_argument("--clock", dest="clock", action="store_true", default=True,
                        help="publish /clock with bag time (default)")
    parser.add_argument("--no-clock", dest="clock", action="store_false", help="do not publish /clock")
    parser.add_argument("--clock-hz", type=float, default=100.0, metavar="HZ",
                        help="/clock rate between messages (default: 100)")
    parser.add_argument("--delay", "-d", type=float, default=0.0, metavar="SEC",
                        help="wait this long after creating the publishers, so subscribers can match (default: 0)")
    parser.add_argument("--wait-for-acked", type=float, default=5.0, metavar="SEC",
                        help="at the end, wait up to this long for reliable subscribers to acknowledge the last "
                             "messages, so they are not lost when the player exits (Fast DDS acknowledges on "
                             "its heartbeat, about every 3 s); 0: do not wait (default: 5)")
    parser.add_argument("--no-large-data-profile", dest="large_data_profile", action="store_false", default=True,
                        help="do not give this process the package's Fast DDS profile for large images "
                             f"(by default it sets {' and '.join(PROFILE_ENV_VARS)} to "
                             "config/fastdds_large_images.xml unless one is set already; without it, "
                             "Fast DDS loses most full-size images between processes)")
    return parser


def main(argv: Optional[Sequence[str]] = None) -> int:
    args = build_parser().parse_args(argv)
    if not args.rate > 0:
        print(f"rtm3d-play: error: --rate must be > 0, got {args.rate}", file=sys.stderr)
        return 2
    # SIGTERM (timeout, systemd) and SIGHUP stop the player like Ctrl-C: publishers closed cleanly.
    with terminate_as_interrupt() as state:
        try:
            summary = play(args.bag, rate=args.rate, loop=args.loop, topics=args.topics, clock=args.clock,
                           clock_hz=args.clock_hz, delay=args.delay, wait_for_acked=args.wait_for_acked,
                           large_data_profile=args.large_data_profile)
        except BagError as err:
            print(f"rtm3d-play: error: {err}", file=sys.stderr)
            return 1
        except KeyboardInterrupt as exc:  # during start-up, before anything was published
            print(f"rtm3d-play: interrupted by {interrupt_name(exc)}", file=sys.stderr)
            return exit_status(exc)
    print(summary.format())
    if summary.interrupted:
        return 128 + int(state.signum or signal.SIGINT)
    return 0


if __name__ == "__main__":
    sys.exit(main())
