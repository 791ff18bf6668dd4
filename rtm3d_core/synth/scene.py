"""Sampling of synthetic road scenes: a straight road with lanes, sidewalks and building blocks,
and Cars, Pedestrians and Cyclists placed like traffic (KITTI-like sizes, depths 4-60 m).

Everything is drawn from the ``numpy.random.Generator`` passed in, so one generator seeded per
frame gives the same scene whatever else is generated before or after it.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Dict, List, Optional, Sequence, Tuple

import numpy as np

from rtm3d_core.core.geometry import box_keypoints, projected_box2d, wrap_angle
from .camera import KITTI_CAMERA_HEIGHT, level_to_camera

CLASSES: Tuple[str, ...] = ("Car", "Pedestrian", "Cyclist")
#: KITTI train-set statistics of (h, w, l): mean and standard deviation, metres.
DIMENSION_STATS: Dict[str, Tuple[Tuple[float, float, float], Tuple[float, float, float]]] = {
    "Car": ((1.53, 1.63, 3.88), (0.14, 0.10, 0.43)),
    "Pedestrian": ((1.76, 0.66, 0.84), (0.11, 0.14, 0.23)),
    "Cyclist": ((1.74, 0.60, 1.76), (0.09, 0.12, 0.18)),
}
CLASS_PROBABILITIES = (0.70, 0.20, 0.10)
DEPTH_RANGE = (4.0, 60.0)
MAX_OBJECTS = 12
# Footprints are grown by this much before the overlap test so boxes never touch in 3D either.
BEV_MARGIN = 0.25
# Objects whose 2D box would lie more than this share outside the image are re-drawn: they would
# be a sliver at the border, useless as a training target.
MAX_SAMPLED_TRUNCATION = 0.8
# Per-frame jitter of the camera height around the rig's (suspension, load): sigma and clip, metres.
CAMERA_HEIGHT_JITTER = (0.04, 0.10)

Color = Tuple[int, int, int]  # BGR, like OpenCV
_CAR_COLORS: Tuple[Color, ...] = (
    (40, 40, 200), (170, 90, 30), (230, 230, 230), (185, 185, 180), (35, 35, 40), (60, 110, 50),
    (40, 190, 220), (120, 120, 125), (90, 50, 110), (30, 80, 150),
)
_CLOTHES_COLORS: Tuple[Color, ...] = (
    (120, 60, 30), (40, 40, 40), (50, 50, 170), (60, 140, 60), (150, 150, 150), (30, 160, 220),
    (140, 80, 140), (200, 200, 210),
)
_TROUSER_COLORS: Tuple[Color, ...] = ((90, 50, 30), (35, 35, 35), (80, 80, 80), (60, 90, 110))
_SKIN_COLORS: Tuple[Color, ...] = ((150, 180, 225), (110, 140, 190), (70, 95, 140), (160, 190, 235))
_BIKE_COLORS: Tuple[Color, ...] = ((60, 60, 60), (40, 40, 150), (140, 80, 30), (30, 30, 30))
_HI_VIS_COLORS: Tuple[Color, ...] = ((20, 200, 240), (20, 120, 240), (60, 220, 120), (220, 60, 40))


@dataclass(frozen=True)
class SceneObject:
    """One labelled box: KITTI camera frame, ``location`` = bottom-face centre, dims = (h, w, l).

    ``colors`` holds the class palette picked for this object (see :func:`object_colors`);
    it only changes the looks, never the label.
    """

    type: str
    location: Tuple[float, float, float]
    dimensions: Tuple[float, float, float]
    rotation_y: float
    colors: Dict[str, Color] = field(default_factory=dict)


@dataclass(frozen=True)
class Road:
    """A straight road in the ground plane; ``yaw`` is its heading relative to the camera's z axis.

    Lateral offsets (metres, positive to the right of the road axis when looking along it) are
    measured from the road's left edge ``left``; the camera sits at lateral offset 0.
    """

    yaw: float
    left: float  # lateral offset of the left road edge (negative: left of the camera)
    lane_width: float
    lanes: int
    oncoming_lanes: int  # the leftmost lanes carry oncoming traffic (right-hand traffic)
    sidewalk: float  # sidewalk width on each side

    @property
    def right(self) -> float:
        return self.left + self.lanes * self.lane_width

    def lane_center(self, lane: int) -> float:
        return self.left + (lane + 0.5) * self.lane_width

    def to_camera(self, lateral: np.ndarray, along: np.ndarray) -> np.ndarray:
        """Ground points (x, z) in the camera frame from road coordinates (lateral, along)."""
        lateral, along = np.asarray(lateral, float), np.asarray(along, float)
        s, c = np.sin(self.yaw), np.cos(self.yaw)
        # Road forward direction (sin yaw, cos yaw) and its right normal (cos yaw, -sin yaw).
        return np.stack([lateral * c + along * s, -lateral * s + along * c], axis=-1)

    def split_along(self, spans: np.ndarray) -> np.ndarray:
        """Spans [M, 2] along the road cut into pieces that a flat quad can follow: a straight road
        needs no cut (the spans come back as given); a curved one (see drive.PathRoad) does."""
        return spans

    @property
    def forward_rotation_y(self) -> float:
        """rotation_y of a box heading along the road (away from the camera)."""
        return float(wrap_angle(-np.pi / 2 + self.yaw))


@dataclass(frozen=True)
class Building:
    """A facade parallel to the road: lateral offset, extent along the road, height, colour."""

    lateral: float
    along: Tuple[float, float]
    height: float
    color: Color
    window_color: Color
    floors: int
    windows_per_floor: int


@dataclass(frozen=True)
class Scene:
    """Everything a frame renders: ground height, road, lighting, backdrop and the labelled boxes."""

    camera_height: float  # ground plane is y = camera_height in the level frame (see pitch_deg)
    road: Road
    sun: Tuple[float, float, float]  # unit vector towards the sun, camera frame (y down)
    sky_top: Color
    sky_horizon: Color
    ground_color: Color
    asphalt_color: Color
    sidewalk_color: Color
    buildings: Tuple[Building, ...]
    objects: Tuple[SceneObject, ...]  # in the (pitched) camera frame, as labelled
    # Camera pitch (> 0 down): the road and facades are built level and rotated into the camera
    # frame by camera.level_to_camera; 0 = the level camera frame is the camera frame.
    pitch_deg: float = 0.0


def _pick(rng: np.random.Generator, palette: Sequence[Color], jitter: int = 18) -> Color:
    base = np.asarray(palette[int(rng.integers(len(palette)))], dtype=np.int64)
    return tuple(int(v) for v in np.clip(base + rng.integers(-jitter, jitter + 1, 3), 0, 255))


def object_colors(rng: np.random.Generator, type_: str) -> Dict[str, Color]:
    """A palette for one object of class ``type_`` (keys used by the renderer's decorations)."""
    if type_ == "Car":
        return {"body": _pick(rng, _CAR_COLORS)}
    if type_ == "Pedestrian":
        return {"torso": _pick(rng, _CLOTHES_COLORS), "legs": _pick(rng, _TROUSER_COLORS),
                "skin": _pick(rng, _SKIN_COLORS, 10), "hair": _pick(rng, ((30, 30, 35), (40, 70, 110)), 10)}
    if type_ == "Cyclist":
        return {"torso": _pick(rng, _HI_VIS_COLORS), "bike": _pick(rng, _BIKE_COLORS),
                "skin": _pick(rng, _SKIN_COLORS, 10), "helmet": _pick(rng, _CLOTHES_COLORS)}
    raise ValueError(f"unknown synthetic class {type_!r}; expected one of {CLASSES}")


def sample_dimensions(rng: np.random.Generator, type_: str) -> np.ndarray:
    """(h, w, l) from the class's KITTI statistics, truncated at 2.5 sigma."""
    mean, std = (np.asarray(v) for v in DIMENSION_STATS[type_])
    return mean + std * np.clip(rng.standard_normal(3), -2.5, 2.5)


def bev_corners(location: Sequence[float], dimensions: Sequence[float], rotation_y: float,
                margin: float = 0.0) -> np.ndarray:
    """Footprint corners (x, z) [4, 2] of a box, grown by ``margin`` on every side."""
    h, w, length = dimensions
    corners = box_keypoints(np.asarray(location), np.array([h, w + 2 * margin, length + 2 * margin]),
                            rotation_y)
    return corners[0, :4][:, [0, 2]]


def separating_axis(a: np.ndarray, b: np.ndarray) -> Optional[Tuple[np.ndarray, float]]:
    """For two convex footprints [4, 2]: an axis whose projections of a and b are disjoint and the
    midpoint of the gap along it, or None if they overlap (separating-axis theorem: for two
    rectangles the four edge normals are enough)."""
    for poly in (a, b):
        for k in range(len(poly)):
            edge = poly[(k + 1) % len(poly)] - poly[k]
            axis = np.array([-edge[1], edge[0]])
            pa, pb = a @ axis, b @ axis
            if pa.max() < pb.min():
                return axis, (pa.max() + pb.min()) / 2.0
            if pb.max() < pa.min():
                return axis, (pb.max() + pa.min()) / 2.0
    return None


def footprints_overlap(a: np.ndarray, b: np.ndarray) -> bool:
    return separating_axis(a, b) is None


def _car_pose(rng: np.random.Generator, road: Road) -> Tuple[float, float, float]:
    """(lateral, along, rotation_y): driving in a lane, parked at the kerb, or crossing."""
    forward = road.forward_rotation_y
    mode = rng.random()
    if mode < 0.6:  # driving: oncoming lanes on the left face the camera
        lane = int(rng.integers(road.lanes))
        heading = forward + (np.pi if lane < road.oncoming_lanes else 0.0)
        return road.lane_center(lane) + rng.normal(0, 0.3), rng.uniform(*DEPTH_RANGE), heading + rng.normal(0, 0.05)
    if mode < 0.85:  # parked along either kerb, usually with the flow of that side
        right_side = rng.random() < 0.6
        lateral = road.right - 1.0 if right_side else road.left + 1.0
        heading = forward + (0.0 if right_side else np.pi) + (np.pi if rng.random() < 0.2 else 0.0)
        return lateral + rng.normal(0, 0.15), rng.uniform(*DEPTH_RANGE), heading + rng.normal(0, 0.08)
    # crossing (a junction or a driveway): roughly perpendicular to the road
    heading = forward + np.pi / 2 + (np.pi if rng.random() < 0.5 else 0.0) + rng.normal(0, 0.3)
    return rng.uniform(road.left - 2, road.right + 2), rng.uniform(8.0, DEPTH_RANGE[1]), heading


def _pedestrian_pose(rng: np.random.Generator, road: Road) -> Tuple[float, float, float]:
    forward = road.forward_rotation_y
    if rng.random() < 0.75:  # on a sidewalk, mostly walking along it
        if rng.random() < 0.5:
            lateral = road.left - rng.uniform(0.4, road.sidewalk - 0.4)
        else:
            lateral = road.right + rng.uniform(0.4, road.sidewalk - 0.4)
        if rng.random() < 0.6:
            heading = forward + (np.pi if rng.random() < 0.5 else 0.0) + rng.normal(0, 0.2)
        else:
            heading = rng.uniform(-np.pi, np.pi)
        return lateral, rng.uniform(*DEPTH_RANGE), heading
    heading = forward + np.pi / 2 + (np.pi if rng.random() < 0.5 else 0.0) + rng.normal(0, 0.3)
    return rng.uniform(road.left, road.right), rng.uniform(*DEPTH_RANGE), heading


def _cyclist_pose(rng: np.random.Generator, road: Road) -> Tuple[float, float, float]:
    forward = road.forward_rotation_y
    if rng.random() < 0.8:  # near a kerb, with the flow of that side (sometimes against it)
        right_side = rng.random() < 0.65
        lateral = road.right - 0.8 if right_side else road.left + 0.8
        heading = forward + (0.0 if right_side else np.pi) + (np.pi if rng.random() < 0.15 else 0.0)
        return lateral + rng.normal(0, 0.2), rng.uniform(*DEPTH_RANGE), heading + rng.normal(0, 0.1)
    heading = forward + np.pi / 2 + (np.pi if rng.random() < 0.5 else 0.0) + rng.normal(0, 0.3)
    return rng.uniform(road.left, road.right), rng.uniform(*DEPTH_RANGE), heading


_POSE_SAMPLERS = {"Car": _car_pose, "Pedestrian": _pedestrian_pose, "Cyclist": _cyclist_pose}


def _quantise(location: np.ndarray, dims: np.ndarray, rotation_y: float):
    """Round to the label files' 2 decimals so that the written numbers are exactly what was
    rendered (the 2D box of a re-read label then matches the image to a fraction of a pixel)."""
    loc = tuple(float(v) for v in np.round(location, 2))
    dim = tuple(float(v) for v in np.round(dims, 2))
    ry = float(np.round(wrap_angle(rotation_y), 2))
    if ry < -3.14:  # wrap_angle gives [-pi, pi); keep the rounded value inside it too
        ry = -3.14
    return loc, dim, ry


def _truncation_ok(P: np.ndarray, image_size: Tuple[int, int], loc, dims, ry) -> bool:
    full = projected_box2d(P, np.array(loc), np.array(dims), ry)[0]
    if not np.isfinite(full).all():
        return False
    w, h = image_size  # clipped the way projected_box2d clips, without projecting twice
    clipped = np.clip(full, 0.0, [w - 1.0, h - 1.0, w - 1.0, h - 1.0])
    area_full = (full[2] - full[0]) * (full[3] - full[1])
    area = max(clipped[2] - clipped[0], 0.0) * max(clipped[3] - clipped[1], 0.0)
    return area_full > 0 and area / area_full >= 1.0 - MAX_SAMPLED_TRUNCATION


def sample_objects(rng: np.random.Generator, road: Road, camera_height: float, P: np.ndarray,
                   image_size: Tuple[int, int], count: int, pitch_deg: float = 0.0) -> List[SceneObject]:
    """Up to ``count`` non-intersecting objects in front of the camera (rejection sampling), standing
    on the ground y = camera_height of the level frame, labelled in the camera pitched by ``pitch_deg``
    (upright in the camera frame: see SyntheticCamera)."""
    objects: List[SceneObject] = []
    footprints: List[np.ndarray] = []
    for _ in range(count * 12):
        if len(objects) == count:
            break
        type_ = CLASSES[int(rng.choice(len(CLASSES), p=CLASS_PROBABILITIES))]
        lateral, along, heading = _POSE_SAMPLERS[type_](rng, road)
        x, z = road.to_camera(lateral, along)
        # Small ground unevenness, so the bottom height is not one constant per frame.
        y = camera_height + rng.normal(0.0, 0.02)
        bottom = level_to_camera(np.array([x, y, z]), pitch_deg)
        loc, dims, ry = _quantise(bottom, sample_dimensions(rng, type_), heading)
        colors = object_colors(rng, type_)
        if not DEPTH_RANGE[0] <= loc[2] <= DEPTH_RANGE[1]:
            continue
        footprint = bev_corners(loc, dims, ry, BEV_MARGIN)
        if any(footprints_overlap(footprint, other) for other in footprints):
            continue
        if not _truncation_ok(P, image_size, loc, dims, ry):
            continue
        objects.append(SceneObject(type_, loc, dims, ry, colors))
        footprints.append(footprint)
    return objects


def sample_buildings(rng: np.random.Generator, road: Road, start: Tuple[float, float] = (-10.0, 5.0),
                     end: float = 160.0, sides: Tuple[int, ...] = (-1, 1)) -> Tuple[Building, ...]:
    """Facades along ``sides`` of ``road`` (-1 left, +1 right; in that order): blocks from a start drawn
    in ``start`` up to ``end`` metres along the road, with gaps (side streets, car parks) between some."""
    buildings: List[Building] = []
    for side in sides:
        edge = road.left - road.sidewalk if side < 0 else road.right + road.sidewalk
        along = rng.uniform(*start)
        while along < end:
            length = rng.uniform(8.0, 35.0)
            if rng.random() < 0.8:  # else a gap (a side street, a car park)
                setback = rng.uniform(0.5, 6.0)
                floors = int(rng.integers(1, 6))
                buildings.append(Building(
                    lateral=edge + side * setback, along=(along, along + length),
                    height=floors * rng.uniform(2.8, 3.4) + rng.uniform(0.5, 2.0),
                    color=_pick(rng, ((150, 170, 190), (120, 130, 150), (190, 200, 205), (90, 110, 140),
                                      (170, 160, 150), (80, 90, 90)), 20),
                    window_color=_pick(rng, ((60, 50, 40), (110, 90, 70), (160, 150, 140)), 15),
                    floors=floors, windows_per_floor=int(max(1, length // rng.uniform(2.5, 4.5))),
                ))
            along += length + rng.uniform(0.0, 8.0)
    return tuple(buildings)


def sample_road(rng: np.random.Generator) -> Road:
    lanes = int(rng.integers(2, 5))
    lane_width = rng.uniform(3.0, 3.8)
    oncoming = lanes // 2
    # The camera drives in one of the lanes with the flow, a little off the lane centre.
    ego_lane = int(rng.integers(oncoming, lanes))
    left = -(ego_lane + 0.5) * lane_width + rng.normal(0.0, 0.3)
    return Road(yaw=float(np.clip(rng.normal(0.0, 0.06), -0.15, 0.15)), left=left, lane_width=lane_width,
                lanes=lanes, oncoming_lanes=oncoming, sidewalk=rng.uniform(2.0, 4.5))


def _sun_direction(rng: np.random.Generator) -> Tuple[float, float, float]:
    azimuth = rng.uniform(-np.pi, np.pi)
    elevation = rng.uniform(0.35, 1.2)
    v = np.array([np.cos(elevation) * np.sin(azimuth), -np.sin(elevation), np.cos(elevation) * np.cos(azimuth)])
    return tuple(float(c) for c in v)


def sample_scene(rng: np.random.Generator, P: np.ndarray, image_size: Tuple[int, int],
                 objects: Optional[Sequence[SceneObject]] = None, camera_height: float = KITTI_CAMERA_HEIGHT,
                 pitch_deg: float = 0.0) -> Scene:
    """A random scene for a camera ``camera_height`` metres above the road (jittered per frame by
    CAMERA_HEIGHT_JITTER) pitched down by ``pitch_deg``, seen through P at image_size (for the
    truncation test); with ``objects`` given, those boxes are used instead of sampled ones (the
    backdrop is still random) — the way to render a chosen arrangement, e.g. in tests."""
    sigma, clip = CAMERA_HEIGHT_JITTER
    # Rounded bounds: KITTI's 1.65 +- 0.1 must stay exactly [1.55, 1.75] (byte-identical default data).
    low, high = round(camera_height - clip, 9), round(camera_height + clip, 9)
    camera_height = float(np.clip(rng.normal(camera_height, sigma), low, high))
    road = sample_road(rng)
    overcast = rng.random() < 0.3
    sky_top = _pick(rng, ((170, 170, 165),) if overcast else ((200, 140, 80), (210, 160, 110)), 12)
    sky_horizon = _pick(rng, ((215, 215, 210),) if overcast else ((235, 215, 195),), 10)
    scene_objects: Tuple[SceneObject, ...]
    if objects is None:
        count = int(rng.integers(0, MAX_OBJECTS + 1))
        scene_objects = tuple(sample_objects(rng, road, camera_height, P, image_size, count, pitch_deg))
    else:
        scene_objects = tuple(objects)
    return Scene(
        camera_height=camera_height, road=road, sun=_sun_direction(rng), sky_top=sky_top,
        sky_horizon=sky_horizon,
        ground_color=_pick(rng, ((70, 120, 90), (80, 110, 120), (60, 100, 70), (110, 130, 140)), 15),
        asphalt_color=_pick(rng, ((85, 85, 88), (100, 100, 100), (70, 72, 75)), 8),
        sidewalk_color=_pick(rng, ((145, 150, 155), (120, 125, 135), (160, 160, 160)), 10),
        buildings=sample_buildings(rng, road), objects=scene_objects, pitch_deg=float(pitch_deg),
    )


def make_object(type_: str, location: Sequence[float], dimensions: Optional[Sequence[float]] = None,
                rotation_y: float = 0.0, colors: Optional[Dict[str, Color]] = None,
                rng: Optional[np.random.Generator] = None) -> SceneObject:
    """A SceneObject for hand-made scenes: class-mean dimensions and a fixed palette by default."""
    if type_ not in DIMENSION_STATS:
        raise ValueError(f"unknown synthetic class {type_!r}; expected one of {CLASSES}")
    dims = DIMENSION_STATS[type_][0] if dimensions is None else dimensions
    if colors is None:
        colors = object_colors(rng if rng is not None else np.random.default_rng(0), type_)
    return SceneObject(type_, tuple(float(v) for v in location), tuple(float(v) for v in dims),
                       float(rotation_y), dict(colors))
