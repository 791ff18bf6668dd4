"""Small helpers shared by the adapters: header copies, durations, colours.

Headers are *copied* rather than shared because rclpy message objects are mutable: handing the same
``std_msgs/Header`` instance to the image, the detections and every marker would let one caller's
later edit (say, a relay rewriting ``frame_id``) silently change all the others.
"""
from __future__ import annotations

import math
from typing import Optional, Tuple

from builtin_interfaces.msg import Duration, Time
from std_msgs.msg import ColorRGBA, Header

__all__ = ["copy_header", "seconds_to_duration", "stamp_to_seconds", "bgr_to_rgba"]


def copy_header(header: Optional[Header], frame_id: Optional[str] = None) -> Header:
    """A fresh ``Header`` equal to ``header`` (an empty one for None), ``frame_id`` overridden if given."""
    out = Header()
    if header is not None:
        out.stamp = Time(sec=header.stamp.sec, nanosec=header.stamp.nanosec)
        out.frame_id = header.frame_id
    if frame_id is not None:
        out.frame_id = frame_id
    return out


def stamp_to_seconds(stamp: Time) -> float:
    """A ``builtin_interfaces/Time`` (a header's stamp) in seconds."""
    return float(stamp.sec) + 1e-9 * float(stamp.nanosec)


def seconds_to_duration(seconds: float) -> Duration:
    """``builtin_interfaces/Duration`` of a non-negative number of seconds (0 = rviz's "forever").

    Negative or non-finite values are a configuration mistake, not something to round quietly.
    """
    seconds = float(seconds)
    if not math.isfinite(seconds) or seconds < 0.0:
        raise ValueError(f"duration must be a finite, non-negative number of seconds, got {seconds}")
    sec = int(math.floor(seconds))
    nanosec = int(round((seconds - sec) * 1e9))
    if nanosec >= 1_000_000_000:  # 0.9999999999 s rounds up to a whole second
        sec, nanosec = sec + 1, nanosec - 1_000_000_000
    return Duration(sec=sec, nanosec=nanosec)


def bgr_to_rgba(color_bgr: Tuple[int, int, int], alpha: float = 1.0) -> ColorRGBA:
    """rviz colour (RGBA floats in [0, 1]) of an OpenCV BGR 0-255 colour, as ``class_color`` gives."""
    b, g, r = (float(c) / 255.0 for c in color_bgr)
    return ColorRGBA(r=r, g=g, b=b, a=float(alpha))
