"""Why the node gets no images: starvation, transport losses and QoS mismatches, without DDS.

"no images received" is what a user sees when a camera driver publishes full-size images with Fast
DDS's default transports: discovery works (the publisher matches), CameraInfo arrives (it is
small), but the ~1.4 MB (KITTI) to 6 MB (1080p) images are fragmented into UDP datagrams or do not
fit the default 0.5 MB shared-memory segment, and most never arrive. :class:`InputMonitor` turns
what the node can observe into one line naming the likely cause and the fixes:

* **starved**: the image subscription has matched publishers, yet no image arrived for
  ``starved_after_s`` seconds (since the match, or since the last image);
* **lost**: DDS reported image samples lost on the subscription (its ``message_lost`` event: a
  best-effort reader saw sequence numbers go by whose samples never completed);
* **incompatible QoS**: a publisher offers QoS this subscription cannot match (its
  ``incompatible_qos`` event), e.g. a best-effort camera and a reliability override to reliable.

The node feeds it from its callbacks and its ~1 Hz diagnostics timer, logs what
:meth:`InputMonitor.check` says to log (the onset of a problem, then at most every ``repeat_s``)
and puts the rest into its /diagnostics status (frame_processor.diagnostic_status). All times are
``time.monotonic()`` seconds passed in, so tests drive it with plain numbers.
"""
from __future__ import annotations

import enum
import threading
from dataclasses import dataclass
from typing import Dict, List, Optional, Tuple

__all__ = ["InputHealth", "InputIssue", "InputMonitor", "InputReport"]

STARVED_AFTER_S = 5.0  # a few periods of a 1 Hz camera; past a driver that matches before it streams
LOST_WINDOW_S = 10.0  # a loss report stays in /diagnostics this long after the last loss event
REPEAT_S = 30.0  # while a problem lasts, its warning is repeated this often (not every tick)
# Fast DDS's default shared-memory segment is 512 KiB: larger messages cannot take that path.
DEFAULT_SHM_SEGMENT_BYTES = 512 * 1024

PROFILE_HINT = ("start the image publisher (camera driver, rtm3d-play) with "
                "FASTRTPS_DEFAULT_PROFILES_FILE (Fast DDS 3: FASTDDS_DEFAULT_PROFILES_FILE) set to "
                "share/rtm3d_ros/config/fastdds_large_images.xml")


class InputIssue(str, enum.Enum):
    STARVED = "starved"
    LOST = "lost"
    INCOMPATIBLE_QOS = "incompatible_qos"


@dataclass(frozen=True)
class InputReport:
    issue: InputIssue
    message: str  # one line: what is observed, the likely cause, the fixes


@dataclass(frozen=True)
class InputHealth:
    """The result of one :meth:`InputMonitor.check`."""

    problems: Tuple[InputReport, ...]  # every problem active now
    to_log: Tuple[InputReport, ...]  # those the node should log now (new, or ``repeat_s`` since the last line)
    values: Tuple[Tuple[str, str], ...]  # key/values for /diagnostics

    @property
    def ok(self) -> bool:
        return not self.problems


class InputMonitor:
    """What arrives on the image subscription, and what DDS says about it (thread-safe: the node's
    image callback, event callbacks and diagnostics timer may run on different threads)."""

    def __init__(self, topic: str, starved_after_s: float = STARVED_AFTER_S, repeat_s: float = REPEAT_S,
                 lost_window_s: float = LOST_WINDOW_S) -> None:
        self.topic = topic
        self.starved_after_s = float(starved_after_s)
        self.repeat_s = float(repeat_s)
        self.lost_window_s = float(lost_window_s)
        self._lock = threading.Lock()
        self._images = 0
        self._last_image: Optional[float] = None
        self._matched_since: Optional[float] = None  # when publishers were first seen matched (None: none now)
        self._lost_total = 0
        self._last_lost: Optional[float] = None
        self._incompatible_total = 0
        self._incompatible_policy = ""
        self._last_incompatible: Optional[float] = None
        self._logged: Dict[InputIssue, float] = {}  # issue -> when it was last handed out to log

    # ----------------------------------------------------------------- feeding
    def on_image(self, now: float) -> None:
        with self._lock:
            self._images += 1
            self._last_image = now

    def on_message_lost(self, total_count: int, now: float) -> None:
        """From the subscription's ``message_lost`` event (``total_count`` is cumulative)."""
        with self._lock:
            if total_count > self._lost_total:
                self._lost_total = int(total_count)
                self._last_lost = now

    def on_incompatible_qos(self, total_count: int, policy: str, now: float) -> None:
        """From the subscription's ``incompatible_qos`` event; ``policy`` names the last policy that
        did not match (e.g. "RELIABILITY")."""
        with self._lock:
            self._incompatible_total = max(self._incompatible_total, int(total_count))
            self._incompatible_policy = policy
            self._last_incompatible = now

    # ----------------------------------------------------------------- checking
    def check(self, now: float, matched_publishers: int, image_size: Optional[Tuple[int, int]] = None
              ) -> InputHealth:
        """The problems now; ``matched_publishers`` is the subscription's matched publisher count,
        ``image_size`` the (width, height) the last good CameraInfo describes, if any (it makes the
        large-image diagnosis concrete: CameraInfo is small and usually arrives when images do not)."""
        with self._lock:
            if matched_publishers > 0 and self._matched_since is None:
                self._matched_since = now
            elif matched_publishers <= 0:
                self._matched_since = None
            problems: List[InputReport] = []
            starved = self._starved_for(now)
            if starved is not None:
                problems.append(InputReport(InputIssue.STARVED, self._starved_message(
                    starved, matched_publishers, image_size)))
            if self._last_lost is not None and now - self._last_lost < self.lost_window_s:
                problems.append(InputReport(InputIssue.LOST, self._lost_message(image_size)))
            # An incompatible publisher never sends us anything; once images arrive after the event
            # (from another, compatible publisher) it no longer starves the node.
            if self._last_incompatible is not None and (self._last_image is None
                                                        or self._last_image < self._last_incompatible):
                problems.append(InputReport(InputIssue.INCOMPATIBLE_QOS, self._qos_message()))
            to_log = []
            active = {p.issue for p in problems}
            for p in problems:
                last = self._logged.get(p.issue)
                if last is None or now - last >= self.repeat_s:
                    self._logged[p.issue] = now
                    to_log.append(p)
            for issue in list(self._logged):
                if issue not in active:
                    del self._logged[issue]  # resolved: a recurrence is news again
            since = None if self._last_image is None else now - self._last_image
            values = (
                ("image topic", self.topic),
                ("image publishers matched", str(max(0, int(matched_publishers)))),
                ("images received", str(self._images)),
                ("seconds since last image", "never" if since is None else f"{since:.1f}"),
                ("images lost in transport (DDS)", str(self._lost_total)),
                ("incompatible QoS publishers seen", str(self._incompatible_total)),
            )
            return InputHealth(tuple(problems), tuple(to_log), values)

    def _starved_for(self, now: float) -> Optional[float]:
        if self._matched_since is None:
            return None
        since = max(self._matched_since, self._last_image if self._last_image is not None else self._matched_since)
        waited = now - since
        return waited if waited >= self.starved_after_s else None

    def _starved_message(self, waited: float, publishers: int, image_size: Optional[Tuple[int, int]]) -> str:
        what = "no image" if self._last_image is None else "no image since the last one"
        return (f"{what} for {waited:.0f} s on {self.topic} although {publishers} publisher"
                f"{'s are' if publishers != 1 else ' is'} matched: likely {self._large_cause(image_size)}; "
                f"fix: {self._fixes()}")

    def _lost_message(self, image_size: Optional[Tuple[int, int]]) -> str:
        return (f"DDS lost {self._lost_total} image(s) on {self.topic} in transport: likely "
                f"{self._large_cause(image_size)}; fix: {self._fixes()}")

    def _qos_message(self) -> str:
        policy = self._incompatible_policy or "unknown"
        return (f"a publisher on {self.topic} offers QoS incompatible with this subscription (policy {policy}): "
                f"none of its images will arrive; fix: match the publisher, e.g. for a best-effort camera "
                f"qos_overrides.{self.topic}.subscription.reliability:=best_effort (the node's default), or "
                f"make the publisher reliable / volatile")

    @staticmethod
    def _large_cause(image_size: Optional[Tuple[int, int]]) -> str:
        if image_size is not None:
            w, h = image_size
            mb = w * h * 3 / 1e6
            size = f"{w}x{h} images (~{mb:.1f} MB a frame as bgr8, per the CameraInfo)"
            if w * h * 3 <= DEFAULT_SHM_SEGMENT_BYTES:
                return f"{size} lost between publisher and node (network or a starved publisher)"
        else:
            size = "full-size images"
        return (f"{size} over Fast DDS's default transports (UDP fragments are lost, the default "
                f"shared-memory segment holds 0.5 MB)")

    def _fixes(self) -> str:
        return (f"{PROFILE_HINT}; or, with a reliable publisher, make this subscription reliable "
                f"(-p qos_overrides.{self.topic}.subscription.reliability:=reliable); "
                f"under Cyclone DDS or across hosts raise net.core.rmem_max; or use compressed:=true")
