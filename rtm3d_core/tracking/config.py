"""How the tracker behaves: per-class motion noise, gating, track birth and death, measurement noise.

Every number is in SI units (metres, seconds, radians). The motion model is constant velocity on the
ground plane and constant yaw rate, driven by white acceleration noise (rtm3d_core.tracking.kalman);
``MotionNoise`` sets how fast each class's velocity and yaw rate may wander.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Dict, Optional, Tuple

from rtm3d_core.tracking.box_flow import BoxFlowConfig


@dataclass(frozen=True)
class MotionNoise:
    """One class's process noise and the uncertainty of a newborn track's velocity.

    The walks are continuous white noise on the acceleration (and angular acceleration): the standard
    deviation of the velocity's (yaw rate's) change over one second, growing with the square root of
    time. Small values trust the constant-velocity model (smooth velocities, slow to follow a brake or
    a turn), large ones the detections (noisy velocities from noisy monocular depth)."""

    velocity_walk: float  # m/s per sqrt(s), each of vx, vz
    yaw_rate_walk: float  # rad/s per sqrt(s)
    initial_speed_sigma: float  # m/s, per axis: a track's first detection says nothing of its velocity
    initial_yaw_rate_sigma: float  # rad/s


def default_motion() -> Dict[str, MotionNoise]:
    """Vehicles move smoothly; pedestrians start, stop and turn on the spot, so their noise is higher
    in absolute terms and much higher relative to their speed (36 % of a 1.4 m/s walk in one second,
    against 2 % of a 10 m/s car's)."""
    return {
        "Car": MotionNoise(velocity_walk=0.2, yaw_rate_walk=0.2, initial_speed_sigma=10.0,
                           initial_yaw_rate_sigma=0.3),
        "Cyclist": MotionNoise(velocity_walk=0.3, yaw_rate_walk=0.3, initial_speed_sigma=5.0,
                               initial_yaw_rate_sigma=0.5),
        "Pedestrian": MotionNoise(velocity_walk=0.5, yaw_rate_walk=1.0, initial_speed_sigma=2.0,
                                  initial_yaw_rate_sigma=1.0),
    }


@dataclass
class TrackerConfig:
    """Settings of :class:`rtm3d_core.tracking.Tracker`."""

    motion: Dict[str, MotionNoise] = field(default_factory=default_motion)
    # For a class missing from ``motion``.
    default_motion: MotionNoise = MotionNoise(velocity_walk=0.3, yaw_rate_walk=0.5, initial_speed_sigma=5.0,
                                              initial_yaw_rate_sigma=0.5)
    # Maneuvers (a brake, a turn) against the smooth motion model (rtm3d_core.tracking.maneuver): each
    # track's velocity walk variance is scaled by a factor in [1, max_noise_scale], multiplied every
    # update by T / maneuver_threshold, T the chi-square (2 dof, mean 2) statistic of the track's
    # whitened ground-plane innovations averaged with weight maneuver_memory on the past.
    # max_noise_scale = 1: off.
    maneuver_memory: float = 0.7
    maneuver_threshold: float = 3.0
    max_noise_scale: float = 100.0
    # Squared Mahalanobis distance of a detection's ground-plane position from a track's prediction above
    # which the pair is not matched: the chi-square 99 % quantile for 2 degrees of freedom.
    gate_mahalanobis_sq: float = 9.21
    # Second chance for a confirmed track left without a detection in the first round: it may take a
    # still free detection of its class this far (chi-square 2 dof at 1 - 1e-8, 6 sigma) - its model
    # has lagged behind a maneuver; a new object's detection is rarely that close to a lost track.
    recapture_gate_mahalanobis_sq: float = 36.8
    # Only a detection scoring at least this (per class; a class not listed: any) starts a track; any
    # detection may update one (ByteTrack's two thresholds, in one association). The detector's score is the
    # centre's times the fit's quality and depth certainty (decode.py), so far and doubtful boxes score
    # 0.04-0.2: among them false cars beside real ones, whose tracks lived on low-score boxes, took the real
    # car's detection when its own track lagged, and held the largest velocity errors. Car 0.15, chosen
    # on the tuning drives (seeds 9300, 9500, 9700, with the box flow) from 0.1-0.3: velocity RMSE 1.11 /
    # 1.02 / 1.13 -> 0.91 / 0.79 / 1.03 m/s, Car MOTA +1.4 / +0.1 / 0, tracked Car AP_BEV +0.1 / +1.7 /
    # -0.2 (without poses -2.8 / +1.9 / -0.4); for every class it cost Cyclists 6.7 points on seed 9500,
    # so Cyclists and Pedestrians start from any detection.
    birth_min_score: Dict[str, float] = field(default_factory=lambda: {"Car": 0.15})
    # A track is output once it has been matched in this many consecutive frames.
    min_hits: int = 3
    # A confirmed track survives this many consecutive missed frames and is deleted at the next miss;
    # None: max_coast_s * frame_rate_hz, rounded. A tentative track dies at its first miss.
    max_misses: Optional[int] = None
    max_coast_s: float = 0.5
    frame_rate_hz: float = 10.0
    # Output confirmed tracks that were not matched this frame too (their predicted box, coasting=True).
    output_coasting: bool = False
    # Each track keeps its last this many filtered bottom-face centres (Track.trail, for rviz trails); 0: none
    # (Track.trail None), which costs nothing.
    trail_length: int = 0
    # A stamp earlier than the previous one, or later by more than this, resets every track.
    time_jump_reset_s: float = 1.0
    # What the tracks report is less certain than the filter believes: the filter assumes white detection
    # noise, but a monocular model's depth errors persist over frames (the shipped model's, cars: lag-1
    # autocorrelation 0.4-0.6 at every range), so averaging frames shrinks the filter's covariance faster
    # than the error. The reported covariances (Track.box.covariance's x and z rows and columns,
    # Track.velocity_covariance) are the filter's times these factors (variance units); the filter itself is
    # unchanged (inflating its measurement noise instead made the boxes and velocities worse). Measured with
    # the shipped model on the tuning drives (seeds 9300, 9500, 9700, 4 x 100 frames each; cars within 40 m,
    # tracks >= 10 frames), the default tracker (with the heading constraint): the median normalised error
    # (NEES, 2 dof, ideal 1.39) was 7.4 / 10.4 / 9.4 for the position and 2.4 / 1.0 / 2.2 for the velocity
    # with ego poses (3.4 / 2.1 / 3.0 without), i.e. factors 5.3-7.5 and 0.7-1.7 (1.5-2.5): 6.5 and 2.0, the
    # velocity's a compromise between tracking with poses and without (benchmarks/tracking.py prints the
    # coverage for a model of yours). Before the heading constraint, seed 9300 alone: 4.5 and 2.0. 1.0: the
    # filter's own covariances.
    reported_position_variance_scale: float = 6.5
    reported_velocity_variance_scale: float = 2.0
    # The persistent part of the detections' depth error (kalman.py): this share of each detection's variance
    # along its viewing ray is a bias the state estimates, decaying with this time constant; the rest is
    # white. 0 (default): the white-noise filter. 0.7 / 0.2 s (lag-1 autocorrelation share * exp(-0.1 s /
    # time) = 0.42, the low end of the shipped model's cars' 0.4-0.6) was the best of shares 0.3-0.7 and
    # times 0.1-3 s on the tuning drives (seeds 9300, 9500, 9700, with the box flow and birth_min_score):
    # velocity RMSE 0.91 / 0.79 / 1.03 -> 0.86 / 0.72 / 0.97 m/s, but Car MOTA -1.8 / +2.7 / -2.2 and,
    # without ego poses, tracked Car AP_BEV -5.4 / -0.3 / +0.6; on unseen drives (seed 9100) tracking
    # without poses lost 6 points of Car MOTA. A mixed result, so off (README, Figures, Tracking). Only
    # for the classes listed: on Cyclists it cost up to 11 points of AP_BEV.
    depth_bias_share: float = 0.0
    depth_bias_time_s: float = 0.2
    depth_bias_classes: Tuple[str, ...] = ("Car",)
    # Floors on a detection's standard deviations (the solver's covariance can be over-confident): the
    # covariance is scaled per axis to at least these, keeping its correlations.
    position_sigma_floor: float = 0.1  # m, each of x, y, z
    yaw_sigma_floor: float = 0.05  # rad
    # Noise of a detection without a covariance, along and across the viewing ray, as a fraction of its
    # ground-plane range (monocular depth error grows with distance; the lateral error much more slowly).
    default_depth_sigma_per_m: float = 0.05
    default_lateral_sigma_per_m: float = 0.01
    default_height_sigma_per_m: float = 0.01
    default_yaw_sigma: float = 0.3  # rad
    # A box cut by the image's left or right edge (its 2D box within edge_margin_px of it; the tracker needs the
    # image or its size) updates a confirmed track's position and yaw but not its velocity: its keypoints lie
    # outside the image, and as a car leaves the view its boxes drift (for the shipped model: away, a parked
    # car read as driving off at 3-7 m/s; their covariances far too sure, median NEES 68 against 2 inside the
    # image at 0-20 m). On the tuning drives (seeds 9300, 9500, 9700) such boxes were 6-10 % of the velocity
    # samples and 10-31 % of the squared error; holding the velocity brought the RMSE 0.90 / 0.70 / 0.77 ->
    # 0.86 / 0.55 / 0.77 m/s, Car AP_BEV 75.2 / 77.3 / 75.0 -> 75.2 / 77.8 / 75.0 (without poses 72.0 / 70.8 /
    # 77.2 -> 72.0 / 71.6 / 76.5), MOTA within 0.6; the relative velocity without poses 1.06 / 0.85 / 1.04 ->
    # 1.04 / 0.76 / 1.11. Holding it for new tracks too cost 2-5 points of Car AP
    # (a car entering the view at its edge learned no velocity); 10-100x their noise instead cost 1-3.
    # False: such boxes update everything.
    edge_holds_velocity: bool = True
    edge_margin_px: float = 2.0
    # Random walk of the bottom-face height (m / sqrt(s)): the road is not flat, the ego pitches.
    height_walk_sigma: float = 0.2
    # Dimensions are a running mean of the matched detections' over the last ~this many hits.
    dimension_window: int = 10
    # Weight of the newest matched detection in the track's smoothed detection score.
    score_smoothing: float = 0.3
    # With ego poses (absolute velocities), a track of these classes moving at least this fast and
    # sure of it (speed > 3 sigma) whose heading points against its velocity has its heading turned by
    # pi: the yaw flip only keeps the heading consistent with itself, this fixes a track born flipped.
    # None: off.
    heading_from_motion_min_speed: Optional[float] = 2.0
    heading_from_motion_classes: Tuple[str, ...] = ("Car", "Cyclist")
    # With ego poses, the tracks of these classes have their velocity held to their heading (a car does not
    # drive sideways; Tracker._constrain_to_heading): sideways speed 0 with this sigma (m/s: side slip, and the
    # heading's own change within a frame), gated at this squared normalised innovation. Found by splitting
    # the tuning drives' car velocity errors along and across the true heading: 14-32 % of the squared error
    # was sideways, which a car cannot do. Sigma 0.2 chosen from 0.1 / 0.2 / 0.3 / 0.5 / 1.0 on the tuning
    # drives (seeds 9300, 9500, 9700, with the box flow and the birth threshold): velocity RMSE 0.91 / 0.79 /
    # 1.03 -> 0.90 / 0.70 / 0.77 m/s, Car MOTA 75.5 / 67.6 / 80.6 -> 78.1 / 67.1 / 85.4, tracked Car
    # AP_BEV 72.4 / 70.9 / 77.0 -> 75.2 / 77.3 / 75.0; the gate (4 / 9 / 25) hardly mattered. For
    # Cyclists it cost 3-7 points of AP_BEV (their boxes' yaw is less sure), so cars only. () : off.
    heading_velocity_classes: Tuple[str, ...] = ("Car",)
    heading_velocity_sigma: float = 0.2
    heading_velocity_gate_sq: float = 9.0

    # The flow of the boxes (rtm3d_core.tracking.box_flow): tracks of these classes matched in this frame and
    # in their key frame are also updated with how far their box moved between the two images, when
    # Tracker.update is given them: a measurement of the velocity that does not come from the network's
    # depth. () or no images: off. Pedestrians are not rigid.
    flow_classes: Tuple[str, ...] = ("Car",)
    flow: BoxFlowConfig = field(default_factory=BoxFlowConfig)
    # Factor on the fitted translation's standard deviation (the fit's own is too sure: neighbouring
    # corners' flow errors are not independent; with 1.5-2 the labelled boxes' flow errors on the tuning
    # drives have a median NEES near the ideal), and the gate on its squared normalised innovation: 5 sigma,
    # not a chi-square quantile, because the filter's own velocity covariance is too sure (the reported
    # one is widened, reported_velocity_variance_scale) and a tighter gate refused the corrections of
    # tracks whose velocity was wrong. Chosen on two tuning seeds (9300, 9500) from 1.5 / 2 / 3 and 9 / 25.
    flow_sigma_scale: float = 1.5
    flow_gate_sq: float = 25.0
    # Frames between the two images of a measurement; a track missed meanwhile may take this many frames
    # more, beyond which it starts a new key frame.
    flow_baseline_frames: int = 1
    flow_max_gap_frames: int = 2

    def __post_init__(self) -> None:
        problems = [text for bad, text in (
            (self.min_hits < 1, "min_hits must be >= 1"),
            (not 0.0 < self.gate_mahalanobis_sq <= self.recapture_gate_mahalanobis_sq,
             "need 0 < gate_mahalanobis_sq <= recapture_gate_mahalanobis_sq"),
            (not 0.0 <= self.maneuver_memory < 1.0, "maneuver_memory must be in [0, 1)"),
            (self.max_noise_scale < 1.0 or self.maneuver_threshold <= 0.0,
             "need max_noise_scale >= 1 and maneuver_threshold > 0"),
            (self.position_sigma_floor <= 0.0 or self.yaw_sigma_floor <= 0.0, "the noise floors must be > 0"),
            (self.time_jump_reset_s <= 0.0, "time_jump_reset_s must be > 0"),
            (self.trail_length < 0, "trail_length must be >= 0"),
            (not (self.reported_position_variance_scale > 0.0 and self.reported_velocity_variance_scale > 0.0),
             "the reported variance scales must be > 0"),
            (not (self.flow_sigma_scale > 0.0 and self.flow_gate_sq > 0.0),
             "flow_sigma_scale and flow_gate_sq must be > 0"),
            (not 0.0 <= self.depth_bias_share < 1.0 or not self.depth_bias_time_s > 0.0,
             "need 0 <= depth_bias_share < 1 and depth_bias_time_s > 0"),
            (not (self.heading_velocity_sigma > 0.0 and self.heading_velocity_gate_sq > 0.0),
             "heading_velocity_sigma and heading_velocity_gate_sq must be > 0"),
            (self.flow_baseline_frames < 1 or self.flow_max_gap_frames < 0,
             "need flow_baseline_frames >= 1 and flow_max_gap_frames >= 0"),
        ) if bad]
        if problems:
            raise ValueError("TrackerConfig: " + "; ".join(problems))

    def misses_allowed(self) -> int:
        """Consecutive misses a confirmed track survives."""
        if self.max_misses is not None:
            return int(self.max_misses)
        return max(1, int(round(self.max_coast_s * self.frame_rate_hz)))

    def motion_of(self, class_name: str) -> MotionNoise:
        """The motion noise of ``class_name`` (``default_motion`` for an unlisted class)."""
        return self.motion.get(class_name, self.default_motion)
