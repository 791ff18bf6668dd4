"""3D multi-object tracking of the detector's monocular boxes (pure numpy/scipy): per-track Kalman
filters on the ground plane fed with each detection's own covariance (optionally part of a car's depth
error a persistent bias the state carries), class-gated Mahalanobis assignment, the pi heading
ambiguity, ego-motion compensation from ego poses and, with them, cars' velocities held to their heading.

    tracker = Tracker(TrackerConfig())
    tracks = tracker.update(detections, stamp_s, ego_pose=None)  # List[Track], camera frame
    # with the image and the 3x4 P of the detections: the cars' box flow too (box_flow.py)
    tracks = tracker.update(detections, stamp_s, ego_pose=None, image=bgr, camera_matrix=P)

Modules: ``config`` (TrackerConfig), ``kalman`` (the filters), ``maneuver`` (process noise that follows
a lagging filter), ``association`` (gating and assignment), ``heading`` (the yaw flip), ``frames``
(tracking frame and ego motion), ``measurement`` (detections as arrays with their noise), ``box_flow``
(how far a box moved between two images, from the flow of its pixels), ``bank`` (the live tracks'
stacked state), ``track`` (the output type), ``tracker`` (Tracker).
"""
from rtm3d_core.tracking.config import MotionNoise, TrackerConfig
from rtm3d_core.tracking.track import Track
from rtm3d_core.tracking.tracker import FrameStats, Tracker

__all__ = ["FrameStats", "MotionNoise", "Track", "Tracker", "TrackerConfig"]
