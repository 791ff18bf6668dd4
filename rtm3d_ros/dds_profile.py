"""The Fast DDS profile for large images (config/fastdds_large_images.xml) and how a process gets it.

Fast DDS reads its default XML profile from an environment variable when the first participant of a
process is created, so the variable has to be set before ``rclpy.init`` (rtm3d-play) or in the
environment the process starts with (the launch file, the DDS tests). Fast DDS 2.x (ROS 2 Jazzy)
reads ``FASTRTPS_DEFAULT_PROFILES_FILE``, Fast DDS 3.x ``FASTDDS_DEFAULT_PROFILES_FILE``: both are
set, so the same code works on either. Other RMWs ignore them.

Measured on one machine, two processes, 5 bgr8 1242x375 frames 0.2 s apart into a sensor-data
(best-effort) subscriber: 0-3 of 5 arrive with Fast DDS's default transports, 5 of 5 when the
*publisher* uses this profile.
"""
from __future__ import annotations

from typing import Dict, Mapping, Optional

from .package_files import package_file

__all__ = ["PROFILE_ENV_VARS", "PROFILE_NAME", "large_data_profile", "large_data_profile_env"]

PROFILE_NAME = "fastdds_large_images.xml"
# Fast DDS 2.x name first: it is the one ROS 2 Jazzy's Fast DDS reads.
PROFILE_ENV_VARS = ("FASTRTPS_DEFAULT_PROFILES_FILE", "FASTDDS_DEFAULT_PROFILES_FILE")


def large_data_profile() -> str:
    """``<share>/config/fastdds_large_images.xml`` (installed) or ``<repo>/config/...`` (source tree)
    if that file exists, else ""."""
    return package_file("config", PROFILE_NAME)


def large_data_profile_env(environ: Mapping[str, str], profile: Optional[str] = None) -> Dict[str, str]:
    """The variables to add to ``environ`` so Fast DDS loads the large-image profile.

    A profile the user already chose wins: if either variable is set, the result only copies that
    file into the other one (a user who set the Fast DDS 3 name on Jazzy, or the reverse, meant the
    same file), so nothing the user set is overwritten. ``profile`` defaults to
    :func:`large_data_profile`; {} when there is none.
    """
    chosen = next((environ[v] for v in PROFILE_ENV_VARS if environ.get(v)), "")
    if not chosen:
        chosen = large_data_profile() if profile is None else profile
    if not chosen:
        return {}
    return {v: chosen for v in PROFILE_ENV_VARS if not environ.get(v)}
