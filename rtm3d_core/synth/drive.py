"""The world of a coherent synthetic drive: a gently curving road with buildings, the ego car and road
users that move from frame to frame (what ``rtm3d-synth --sequences`` renders; see sequences.py).

Frames and coordinates
    G, the ground frame: x right, y down, z forward at the start; origin on the road below the camera
    at t = 0, the road surface is y = 0. Headings are angles in the ground plane from +z towards +x
    (KITTI's rotation_y = heading - pi/2 in any frame with these axes).

    Road coordinates (s, l): arc length s along the road's reference line (the line the ego starts
    on) and the lateral offset l to the right of it. The reference line (:class:`RoadPath`) follows a
    curvature profile: straight, or curves of radius >= 400 m joined by linear (clothoid-like)
    transitions. A road user's state is (s, l, phi, speed); phi is its heading relative to the road
    tangent (0 along +s, pi against it).

    The camera rides on the ego at the ego's (s, l), turned by its heading, the camera's height above
    the road and pitched by the camera's pitch, both plus a few centimetres / tenths of a degree of
    suspension. :meth:`World.scene` puts everything into that camera frame: the road as a
    :class:`PathRoad` (a ``Road`` whose ``to_camera`` follows the path), the facades shifted along,
    the road users as SceneObjects, which the renderer and the label code take as they are.

Motion, advanced by dt = 1 / fps (explicit Euler)
    ego: cruises at 7-14 m/s; brakes now and then (on average every 8 s: 1.5-3 m/s^2 for 0.8-2 s,
    then 1 m/s^2 back), its speed kept in EGO_SPEED; keeps its lane: its heading relative to the road
    steers towards the lane centre plus a slowly wandering offset, so its yaw rate is the road's plus
    the steering. Suspension: height and pitch are sums of three sinusoids (0.6-2.2 Hz) plus a
    low-passed pitch dive when braking (squat when accelerating).
    lane (Car): in a driving lane other than the ego's, with or against the flow, wanting 8-17 m/s,
    following whoever is ahead in its lane (1 s time headway, 2 m standstill gap).
    turn (Car): a car of an outer lane that slows to 3.5-5.5 m/s before a side street (a gap of
    >= 10 m between facades) and turns right into it at radius 6-9 m (bicycle model: yaw rate v / R),
    then drives off the road; it is dropped once past the facades.
    parked (Car): at the kerb of a parking lane, speed 0.
    ride (Cyclist): in the strip between parked cars and traffic, with the flow, 4-7 m/s, following.
    walk (Pedestrian): along a sidewalk at 1-1.5 m/s, its heading wandering and pulled back to its line.
    cross (Pedestrian): across the road at 1-1.5 m/s (only where it clears the ego's lane before the
    ego can be near), then turning to walk along the far sidewalk.

    The road is the static scenes' road (2-4 lanes, sample_road) with a parking lane added on each
    side; classes, sizes and colours come from scene.py. At t = 0 the window from 50 m behind to 170 m
    ahead of the ego is filled at densities drawn per drive (:class:`Traffic`); each step, the strip
    that enters the window ahead gets new users (oncoming cars in proportion to their flux), and cars
    faster than the ego come in from behind. Users that leave the window or the road are dropped.
    Track ids count up per drive in order of appearance, so they are stable per object.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field, fields, replace
from typing import Any, Dict, List, Optional, Sequence, Tuple

import numpy as np

from .camera import SyntheticCamera, level_to_camera
from .scene import (BEV_MARGIN, Building, Color, Road, Scene, SceneObject, _quantise, bev_corners, footprints_overlap,
                    object_colors, sample_buildings, sample_dimensions, sample_scene)

PATH_STEP = 1.0  # metres between the samples of the road's reference line
PATH_BEHIND = 120.0  # road behind the start
PATH_AHEAD = 800.0  # road beyond the farthest point the ego can reach
STRAIGHT_SHARE = 0.3  # drives on a straight road
CURVE_RADIUS = (400.0, 1500.0)
CURVE_KNOTS = (80.0, 250.0)  # spacing of the curvature profile's knots, metres
STRAIGHT_KNOT_SHARE = 0.4
EGO_SPEED = (5.5, 14.5)
EGO_CRUISE = (7.0, 14.0)
BRAKE_RATE = 1.0 / 8.0  # braking events per second
BRAKE_DECEL = (1.5, 3.0)
BRAKE_SECONDS = (0.8, 2.0)
RESUME_ACCEL = 1.0
DESIRED_SPEED: Dict[str, Tuple[float, float]] = {
    "lane": (8.0, 17.0), "ride": (4.0, 7.0), "walk": (1.0, 1.5), "cross": (1.0, 1.5)}
TURN_SPEED = (3.5, 5.5)
TURN_RADIUS = (6.0, 9.0)
MIN_SIDE_STREET = 10.0
WINDOW = (-50.0, 170.0)  # along the road from the ego: road users outside it are dropped
RENDER_DEPTH = 120.0  # road users beyond this depth are not drawn
HEADWAY = 1.0
STANDSTILL = {"lane": 2.0, "ride": 1.0, "walk": 0.4}
MAX_ACCEL, MAX_DECEL = 2.5, 7.0
LATERAL_CLEARANCE = 0.05  # bodies closer than this sideways share a lane for following
LATERAL_TIME, HEADING_TIME = 2.5, 0.6  # lane keeping: seconds to close a lateral error, to turn to it
WANDER = {"lane": 0.005, "ride": 0.02, "walk": 0.25}  # heading noise, rad / sqrt(s)
SUSPENSION = (0.025, 0.3)  # peak suspension offsets of the camera height (m) and pitch (degrees)
DIVE_DEG = 0.1  # pitch down per m/s^2 of braking (up when accelerating), low-passed over DIVE_TIME
DIVE_TIME = 0.3
LANE_FLUX_SPEED = 13.0  # typical speed of lane cars, for how many enter the window per second
CLASS_OF = {"lane": "Car", "turn": "Car", "parked": "Car", "ride": "Cyclist", "walk": "Pedestrian",
            "cross": "Pedestrian"}
FOLLOWING = ("lane", "ride", "walk")  # modes that keep a line and follow the one ahead on it


def _integrate(values: np.ndarray) -> np.ndarray:
    """Cumulative trapezoid integral over the path's samples (0 at the first)."""
    return np.concatenate([[0.0], np.cumsum(0.5 * (values[1:] + values[:-1]) * PATH_STEP)])


@dataclass(frozen=True, eq=False)
class RoadPath:
    """The road's reference line in G, sampled every PATH_STEP metres of arc length ``s``."""

    s: np.ndarray
    kappa: np.ndarray  # curvature, 1/m (> 0 turns right)
    theta: np.ndarray  # heading
    x: np.ndarray
    z: np.ndarray

    @property
    def curved(self) -> bool:
        return bool(np.any(self.kappa != 0.0))

    def curvature(self, s: float) -> float:
        return float(np.interp(s, self.s, self.kappa))

    def heading(self, s: np.ndarray) -> np.ndarray:
        return np.interp(s, self.s, self.theta)

    def point(self, s: np.ndarray, lateral: np.ndarray) -> Tuple[np.ndarray, np.ndarray]:
        """G (x, z) of road coordinates (s, l): the reference point plus l along its right normal."""
        theta = self.heading(s)
        return (np.interp(s, self.s, self.x) + lateral * np.cos(theta),
                np.interp(s, self.s, self.z) - lateral * np.sin(theta))


def sample_path(rng: np.random.Generator, length: float) -> RoadPath:
    """A reference line from -PATH_BEHIND to ``length`` metres, heading 0 through the origin at s = 0."""
    s = np.arange(-PATH_BEHIND, length + PATH_STEP, PATH_STEP)
    kappa = np.zeros(len(s))
    if rng.random() >= STRAIGHT_SHARE:
        knots_s, knots_k = [float(s[0])], [0.0]
        while knots_s[-1] < s[-1]:
            knots_s.append(knots_s[-1] + rng.uniform(*CURVE_KNOTS))
            straight = rng.random() < STRAIGHT_KNOT_SHARE
            sign = 1.0 if rng.random() < 0.5 else -1.0
            knots_k.append(0.0 if straight else sign / rng.uniform(*CURVE_RADIUS))
        kappa = np.interp(s, knots_s, knots_k)
    theta = _integrate(kappa)
    theta -= np.interp(0.0, s, theta)
    x, z = _integrate(np.sin(theta)), _integrate(np.cos(theta))
    return RoadPath(s, kappa, theta, x - np.interp(0.0, s, x), z - np.interp(0.0, s, z))


def ground_to_level(x: np.ndarray, z: np.ndarray, eye: Tuple[float, float, float]) -> np.ndarray:
    """Level-frame (x, z) [..., 2] of G points, for a level frame at G (x, z, heading) = ``eye``."""
    dx, dz = np.asarray(x, float) - eye[0], np.asarray(z, float) - eye[1]
    c, s = math.cos(eye[2]), math.sin(eye[2])
    return np.stack([dx * c - dz * s, dx * s + dz * c], axis=-1)


@dataclass(frozen=True)
class PathRoad(Road):
    """The drive's road seen from one frame's camera: lateral offsets (edges, lanes, facades) are road
    coordinates l, ``along`` is measured from the ego's arc length ``origin``; ``eye`` is the camera's
    level frame in G (x, z, heading). The renderer only calls ``to_camera`` and ``split_along``."""

    path: RoadPath
    origin: float
    eye: Tuple[float, float, float]

    def to_camera(self, lateral: np.ndarray, along: np.ndarray) -> np.ndarray:
        lateral, along = np.asarray(lateral, float), np.asarray(along, float)
        x, z = self.path.point(self.origin + along, lateral)
        return ground_to_level(x, z, self.eye)

    def split_along(self, spans: np.ndarray) -> np.ndarray:
        """Pieces of 2 m, or a tenth of their distance, so that the flat quads follow the curve."""
        if not self.path.curved:
            return spans
        pieces = []
        for a0, a1 in np.asarray(spans, float).tolist():
            a = a0
            while a < a1:
                b = min(a1, a + max(2.0, 0.1 * abs(a)))
                pieces.append((a, b))
                a = b
        return np.array(pieces)


def drive_road(road: Road) -> Road:
    """``road`` (a sampled road, camera at lateral 0) with a parking lane added on either side."""
    return replace(road, left=road.left - road.lane_width, lanes=road.lanes + 2,
                   oncoming_lanes=road.oncoming_lanes + 1)


def side_streets(buildings: Sequence[Building], road: Road) -> Dict[int, List[Tuple[float, float]]]:
    """Per side (-1 left, +1 right): the (start, end) along the road of gaps of >= MIN_SIDE_STREET
    metres between facades."""
    out: Dict[int, List[Tuple[float, float]]] = {}
    for side in (-1, 1):
        spans = sorted(b.along for b in buildings if (b.lateral > road.right) == (side > 0))
        out[side] = [(a[1], b[0]) for a, b in zip(spans, spans[1:]) if b[0] - a[1] >= MIN_SIDE_STREET]
    return out


@dataclass(frozen=True)
class Traffic:
    """Expected road users per metre of road of one drive (per driving lane, per side, or per road)."""

    lane: float
    parked: float
    ride: float
    walk: float
    cross: float
    turn_share: float  # share of outer-lane cars that turn off at a side street


def sample_traffic(rng: np.random.Generator) -> Traffic:
    return Traffic(lane=rng.uniform(0.004, 0.02), parked=rng.uniform(0.0, 0.05), ride=rng.uniform(0.0, 0.012),
                   walk=rng.uniform(0.005, 0.04), cross=rng.uniform(0.0, 0.006), turn_share=rng.uniform(0.1, 0.6))


@dataclass(frozen=True, eq=False)
class Suspension:
    """Camera height (m) and pitch (degrees) offsets: per row, a sum of sinusoids."""

    freq: np.ndarray  # [2, 3] Hz
    phase: np.ndarray  # [2, 3] radians
    gain: np.ndarray  # [2, 3]

    @classmethod
    def sample(cls, rng: np.random.Generator) -> "Suspension":
        freq, phase = rng.uniform(0.6, 2.2, (2, 3)), rng.uniform(0.0, 2 * np.pi, (2, 3))
        weight = rng.uniform(0.2, 1.0, (2, 3))
        return cls(freq, phase, weight / weight.sum(axis=1, keepdims=True) * np.array(SUSPENSION)[:, None])

    def offsets(self, t: float) -> Tuple[float, float]:
        height, pitch = (self.gain * np.sin(2 * np.pi * self.freq * t + self.phase)).sum(axis=1)
        return float(height), float(pitch)


@dataclass(frozen=True)
class CameraPose:
    """The camera's level frame in G (x, z, heading), its height above the road and its pitch."""

    x: float
    z: float
    heading: float
    height: float
    pitch_deg: float

    def ground_from_camera(self) -> np.ndarray:
        """4x4 transform of camera-frame points into G (camera = level frame pitched by pitch_deg)."""
        c, s = math.cos(self.heading), math.sin(self.heading)
        cp, sp = math.cos(math.radians(self.pitch_deg)), math.sin(math.radians(self.pitch_deg))
        yaw = np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])
        pitch = np.array([[1.0, 0.0, 0.0], [0.0, cp, -sp], [0.0, sp, cp]])  # level -> camera
        out = np.eye(4)
        out[:3, :3] = yaw @ pitch.T
        out[:3, 3] = (self.x, -self.height, self.z)
        return out


@dataclass
class Ego:
    """The car carrying the camera, in road coordinates."""

    s: float
    lateral: float
    phi: float
    speed: float
    cruise: float
    lane_centre: float
    wander: float = 0.0  # slowly drifting offset of the line it keeps
    brake_left: float = 0.0  # seconds of braking left
    decel: float = 0.0
    accel: float = 0.0
    dive: float = 0.0  # low-passed acceleration, m/s^2, for the pitch


@dataclass
class Agent:
    """A road user (see the module docstring for the modes), in road coordinates."""

    track_id: int
    mode: str
    dims: Tuple[float, float, float]  # h, w, l
    colors: Dict[str, Color]
    s: float
    lateral: float
    phi: float
    speed: float
    desired: float
    direction: int  # +1 along s, -1 against (parked: the way it faces; cross: 0)
    band: float = 0.0  # the line it keeps
    ground: float = 0.0  # height of the road under it (G y, small)
    side: int = 0  # cross: +1 walking towards +l; turn: the side it turns to
    turn_at: Optional[float] = None  # s where a planned turn starts
    turn_radius: float = 0.0
    turn_speed: float = 0.0
    turn_left: float = 0.5 * math.pi  # radians of the turn still to go

    @property
    def type(self) -> str:
        return CLASS_OF[self.mode]


def _base(direction: int) -> float:
    return 0.0 if direction >= 0 else math.pi


def _extent(dims: Sequence[float], phi: float) -> Tuple[float, float]:
    """Half extents of a footprint along the road and across it."""
    _, w, length = dims
    c, s = abs(math.cos(phi)), abs(math.sin(phi))
    return 0.5 * (c * length + s * w), 0.5 * (s * length + c * w)


def _steer(w: float, lateral: float, band: float, speed: float, dt: float, kick: float) -> float:
    """Heading off the road direction (towards +l) turned towards the line ``band``."""
    target = math.atan2(band - lateral, max(speed, 0.5) * LATERAL_TIME)
    return w + (target - w) * min(1.0, dt / HEADING_TIME) + kick


def _advance(path: RoadPath, s: float, lateral: float, phi: float, speed: float,
             dt: float) -> Tuple[float, float, float]:
    """(s, l, ds) after moving ``speed * dt`` with heading phi relative to the road."""
    ds = speed * math.cos(phi) * dt / max(1.0 - path.curvature(s) * lateral, 0.5)
    return s + ds, lateral + speed * math.sin(phi) * dt, ds


def _free_gap(k: int, bodies: Sequence[Tuple[float, float, float, float, int, float]], direction: int) -> float:
    """Distance from body k to the nearest body ahead of it on its line; bodies coming towards it
    are ignored (they pass by). A body is (s, l, half along, half across, direction, speed)."""
    s, lat, ha, hl = bodies[k][:4]
    gap = math.inf
    for j, (s2, lat2, ha2, hl2, d2, v2) in enumerate(bodies):
        if j == k or abs(lat - lat2) > hl + hl2 + LATERAL_CLEARANCE:
            continue
        ahead = direction * (s2 - s)
        if ahead <= 0.0 or (d2 == -direction and v2 > 0.2):
            continue
        gap = min(gap, ahead - ha - ha2)
    return gap


def _new_speed(agent: Agent, gap: float, dt: float) -> float:
    """Following: no faster than the gap allows at HEADWAY, within MAX_ACCEL / MAX_DECEL unless the
    gap is already under the standstill distance."""
    desired = agent.desired
    if agent.turn_at is not None:  # slow down over the last 40 m before the turn
        to_turn = agent.direction * (agent.turn_at - agent.s)
        desired = agent.turn_speed + (desired - agent.turn_speed) * min(max(to_turn / 40.0, 0.0), 1.0)
    standstill = STANDSTILL[agent.mode]
    v = agent.speed
    new = min(desired, max(0.0, (gap - standstill) / HEADWAY), v + MAX_ACCEL * dt)
    if gap >= standstill:
        new = max(new, v - MAX_DECEL * dt)
    return max(new, 0.0)


def _step_ego(ego: Ego, path: RoadPath, rng: np.random.Generator, dt: float) -> None:
    if ego.brake_left > 0.0:
        ego.brake_left -= dt
        accel = -ego.decel
    elif rng.random() < BRAKE_RATE * dt:
        ego.decel, ego.brake_left = rng.uniform(*BRAKE_DECEL), rng.uniform(*BRAKE_SECONDS)
        accel = -ego.decel
    else:
        accel = min(max(ego.cruise - ego.speed, -RESUME_ACCEL), RESUME_ACCEL)
    speed = min(max(ego.speed + accel * dt, EGO_SPEED[0]), EGO_SPEED[1])
    ego.accel, ego.speed = (speed - ego.speed) / dt, speed
    ego.dive += (ego.accel - ego.dive) * min(1.0, dt / DIVE_TIME)
    ego.wander += -ego.wander / 4.0 * dt + 0.15 * math.sqrt(dt) * rng.standard_normal()
    ego.wander = min(max(ego.wander, -0.35), 0.35)
    ego.phi = _steer(ego.phi, ego.lateral, ego.lane_centre + ego.wander, ego.speed, dt, 0.0)
    ego.s, ego.lateral, _ = _advance(path, ego.s, ego.lateral, ego.phi, ego.speed, dt)


def _move(agent: Agent, path: RoadPath, rng: np.random.Generator, dt: float) -> None:
    """One step of an agent whose speed is already set."""
    if agent.mode == "parked":
        return
    if agent.mode in FOLLOWING:
        d = agent.direction
        w = (d * (agent.phi - _base(d)) + math.pi) % (2 * math.pi) - math.pi
        kick = WANDER[agent.mode] * math.sqrt(dt) * rng.standard_normal()
        agent.phi = _base(d) + d * _steer(w, agent.lateral, agent.band, agent.speed, dt, kick)
        agent.s, agent.lateral, _ = _advance(path, agent.s, agent.lateral, agent.phi, agent.speed, dt)
        return
    # Free bodies keep their heading in G: relative to the road it turns back as the road curves.
    agent.s, agent.lateral, ds = _advance(path, agent.s, agent.lateral, agent.phi, agent.speed, dt)
    agent.phi -= path.curvature(agent.s) * ds
    if agent.mode == "turn" and agent.turn_left > 0.0:
        turned = min(agent.speed / agent.turn_radius * dt, agent.turn_left)
        agent.phi += turned
        agent.turn_left -= turned


@dataclass
class World:
    """The state of one drive; :meth:`step` advances it, :meth:`scene` is what the camera sees now."""

    camera: SyntheticCamera
    looks: Scene  # sky, sun and surface colours of the drive (from sample_scene)
    road: Road  # in road coordinates
    path: RoadPath
    buildings: Tuple[Building, ...]
    streets: Dict[int, List[Tuple[float, float]]]
    traffic: Traffic
    suspension: Suspension
    ego: Ego
    ego_rng: np.random.Generator
    traffic_rng: np.random.Generator
    ego_lane: int
    agents: List[Agent] = field(default_factory=list)
    time: float = 0.0
    next_id: int = 0

    @classmethod
    def create(cls, seeds: np.random.SeedSequence, camera: SyntheticCamera, duration: float) -> "World":
        """A drive of ``duration`` seconds through ``camera``. Its parts draw from their own child
        streams of ``seeds`` (looks and road, path, facades of either side, densities and suspension,
        the ego, the road users), each drawn in order along the road or in time: a shorter drive
        is the start of a longer one."""
        looks_rng, path_rng, left_rng, right_rng, params_rng, ego_rng, traffic_rng = (
            np.random.default_rng(s) for s in seeds.spawn(7))
        looks = sample_scene(looks_rng, camera.calib().P2, camera.image_size, (), camera.height_above_ground,
                             camera.pitch_deg)
        road = drive_road(looks.road)
        reach = EGO_SPEED[1] * duration
        path = sample_path(path_rng, reach + PATH_AHEAD)
        end = reach + WINDOW[1] + 40.0
        buildings = (sample_buildings(left_rng, road, end=end, sides=(-1,))
                     + sample_buildings(right_rng, road, end=end, sides=(1,)))
        traffic, suspension = sample_traffic(params_rng), Suspension.sample(params_rng)
        ego_lane = int((0.0 - road.left) // road.lane_width)
        cruise = float(ego_rng.uniform(*EGO_CRUISE))
        ego = Ego(s=0.0, lateral=0.0, phi=float(ego_rng.normal(0.0, 0.01)), speed=cruise, cruise=cruise,
                  lane_centre=road.lane_center(ego_lane))
        world = cls(camera, looks, road, path, buildings, side_streets(buildings, road), traffic, suspension, ego,
                    ego_rng, traffic_rng, ego_lane)
        world.spawn_strip(WINDOW[0], WINDOW[1], 0.0)
        return world

    # -- what the camera sees ------------------------------------------------------------------
    def pose(self) -> CameraPose:
        x, z = self.path.point(self.ego.s, self.ego.lateral)
        height, pitch = self.suspension.offsets(self.time)
        dive = min(max(-DIVE_DEG * self.ego.dive, -0.4), 0.4)
        return CameraPose(float(x), float(z), float(self.path.heading(self.ego.s)) + self.ego.phi,
                          self.camera.height_above_ground + height, self.camera.pitch_deg + pitch + dive)

    def scene(self) -> Tuple[Scene, List[int], CameraPose]:
        """The Scene of the current state in the camera frame, the track id of each of its objects,
        and the camera's pose."""
        pose = self.pose()
        eye = (pose.x, pose.z, pose.heading)
        values = {f.name: getattr(self.road, f.name) for f in fields(Road)}
        values["yaw"] = -self.ego.phi
        road = PathRoad(**values, path=self.path, origin=self.ego.s, eye=eye)
        origin = self.ego.s
        buildings = tuple(replace(b, along=(b.along[0] - origin, b.along[1] - origin)) for b in self.buildings
                          if b.along[1] > origin - 20.0 and b.along[0] < origin + 200.0)
        objects, ids = [], []
        for agent in self.agents:
            obj = self._scene_object(agent, pose)
            if obj is not None:
                objects.append(obj)
                ids.append(agent.track_id)
        scene = replace(self.looks, camera_height=pose.height, road=road, buildings=buildings,
                        objects=tuple(objects), pitch_deg=pose.pitch_deg)
        return scene, ids, pose

    def _scene_object(self, agent: Agent, pose: CameraPose) -> Optional[SceneObject]:
        x_g, z_g = self.path.point(agent.s, agent.lateral)
        x, z = ground_to_level(x_g, z_g, (pose.x, pose.z, pose.heading)).tolist()
        if not -10.0 < z < RENDER_DEPTH or abs(x) > 60.0:
            return None
        heading = float(self.path.heading(agent.s)) + agent.phi
        bottom = level_to_camera(np.array([x, pose.height + agent.ground, z]), pose.pitch_deg)
        loc, dims, ry = _quantise(bottom, np.array(agent.dims), heading - pose.heading - 0.5 * math.pi)
        return SceneObject(agent.type, loc, dims, ry, agent.colors)

    # -- motion ----------------------------------------------------------------------------------
    def step(self, dt: float) -> None:
        """Advance everything by ``dt`` seconds, then drop and add road users at the window's ends."""
        ahead = self.ego.s + WINDOW[1]
        bodies = self._bodies()
        for k, agent in enumerate(self.agents):
            if agent.mode in FOLLOWING:
                agent.speed = _new_speed(agent, _free_gap(k, bodies, agent.direction), dt)
            elif agent.mode == "turn":
                agent.speed = agent.turn_speed
            _move(agent, self.path, self.traffic_rng, dt)
        _step_ego(self.ego, self.path, self.ego_rng, dt)
        self.time += dt
        self._change_modes()
        self.spawn_strip(ahead - self.ego.s, WINDOW[1], dt)
        self._spawn_behind(dt)

    def _bodies(self) -> List[Tuple[float, float, float, float, int, float]]:
        """Every agent's (s, l, half along, half across, direction, speed), the ego's last."""
        bodies = [(a.s, a.lateral, *_extent(a.dims, a.phi), a.direction, a.speed) for a in self.agents]
        bodies.append((self.ego.s - 1.2, self.ego.lateral, 2.3, 0.9, 1, self.ego.speed))
        return bodies

    def _change_modes(self) -> None:
        road, keep = self.road, []
        for a in self.agents:
            if a.mode == "lane" and a.turn_at is not None and a.direction * (a.s - a.turn_at) >= 0.0:
                a.mode = "turn"
            if a.mode == "cross" and (a.lateral - road.right if a.side > 0 else road.left - a.lateral) > 0.6:
                a.mode, a.direction = "walk", 1 if self.traffic_rng.random() < 0.5 else -1
                a.band, a.desired = a.lateral + 0.3 * a.side, a.speed
            rel = a.s - self.ego.s
            off_road = a.lateral < road.left - road.sidewalk - 15.0 or a.lateral > road.right + road.sidewalk + 15.0
            if WINDOW[0] <= rel <= WINDOW[1] and not off_road:
                keep.append(a)
        self.agents = keep

    # -- new road users --------------------------------------------------------------------------
    def spawn_strip(self, a: float, b: float, dt: float) -> None:
        """New road users between ``a`` and ``b`` metres ahead of the ego; oncoming cars also for the
        ``dt`` seconds of their flux through the window's far end."""
        if b <= a:
            return
        rng, t, s0 = self.traffic_rng, self.traffic, self.ego.s
        for lane in range(1, self.road.lanes - 1):
            if lane == self.ego_lane:
                continue
            d = -1 if lane < self.road.oncoming_lanes else 1
            for s in self._positions(t.lane, (b - a) + (LANE_FLUX_SPEED * dt if d < 0 else 0.0), s0 + a, s0 + b):
                self._add(self._lane_car(s, lane, d, rng.uniform(*DESIRED_SPEED["lane"])))
        for side in (-1, 1):
            for s in self._positions(t.parked, b - a, s0 + a, s0 + b):
                self._add(self._parked(s, side))
            for s in self._positions(t.ride, b - a, s0 + a, s0 + b):
                self._add(self._rider(s, side))
            for s in self._positions(t.walk, b - a, s0 + a, s0 + b):
                self._add(self._walker(s, side))
        for s in self._positions(t.cross, b - a, s0 + a, s0 + b):
            self._add(self._crosser(s))

    def _spawn_behind(self, dt: float) -> None:
        """Cars faster than the ego entering the window from behind in the lanes going its way."""
        rng, v = self.traffic_rng, self.ego.speed
        for lane in range(self.road.oncoming_lanes, self.road.lanes - 1):
            if lane == self.ego_lane:
                continue
            s0 = self.ego.s + WINDOW[0]
            for s in self._positions(self.traffic.lane, max(LANE_FLUX_SPEED - v, 0.0) * dt, s0, s0 + 5.0):
                self._add(self._lane_car(s, lane, 1, rng.uniform(max(v + 2.0, DESIRED_SPEED["lane"][0]),
                                                                  DESIRED_SPEED["lane"][1])))

    def _positions(self, density: float, length: float, a: float, b: float) -> List[float]:
        n = int(self.traffic_rng.poisson(max(density * length, 0.0)))
        return sorted(self.traffic_rng.uniform(a, b, n).tolist())

    def _agent(self, mode: str, s: float, lateral: float, phi: float, speed: float, direction: int,
               **extra: Any) -> Agent:
        rng = self.traffic_rng
        type_ = CLASS_OF[mode]
        dims = tuple(float(v) for v in np.round(sample_dimensions(rng, type_), 2))
        colors = object_colors(rng, type_)
        return Agent(-1, mode, dims, colors, float(s), float(lateral), float(phi), float(speed), float(speed),
                     direction, ground=float(rng.normal(0.0, 0.02)), **extra)

    def _lane_car(self, s: float, lane: int, direction: int, desired: float) -> Agent:
        rng = self.traffic_rng
        band = self.road.lane_center(lane) + rng.normal(0.0, 0.15)
        agent = self._agent("lane", s, band, _base(direction), desired, direction, band=band)
        outer = lane == (1 if direction < 0 else self.road.lanes - 2)
        # Drawn whether or not a street is found, so that later draws do not depend on the facades.
        turns = rng.random() < self.traffic.turn_share
        radius, speed = rng.uniform(*TURN_RADIUS), rng.uniform(*TURN_SPEED)
        if outer and turns:
            side = direction  # right turns: forward cars to the right kerb, oncoming ones to the left
            for start, end in self.streets[side][::direction]:
                turn_at = 0.5 * (start + end) - direction * radius
                if direction * (turn_at - s) > 30.0:
                    agent.turn_at, agent.turn_radius, agent.side, agent.turn_speed = turn_at, radius, side, speed
                    break
        return agent

    def _kerb(self, side: int) -> float:
        return self.road.right if side > 0 else self.road.left

    def _parked(self, s: float, side: int) -> Optional[Agent]:
        rng = self.traffic_rng
        lateral = self._kerb(side) - side * (0.95 + rng.normal(0.0, 0.05))
        facing = side if rng.random() >= 0.2 else -side
        agent = self._agent("parked", s, lateral, _base(facing) + rng.normal(0.0, 0.03), 0.0, facing)
        agent.desired = 0.0
        if any(start - TURN_RADIUS[1] - 3.0 < s < end + 3.0 for start, end in self.streets[side]):
            return None  # keep side streets free for the cars that turn into them
        return agent

    def _rider(self, s: float, side: int) -> Agent:
        band = self._kerb(side) - side * 0.5 * (1.95 + self.road.lane_width)
        return self._agent("ride", s, band, _base(side), self.traffic_rng.uniform(*DESIRED_SPEED["ride"]), side,
                           band=band)

    def _walker(self, s: float, side: int) -> Agent:
        rng = self.traffic_rng
        direction = 1 if rng.random() < 0.5 else -1
        half = 0.5 * (self.road.sidewalk - 0.8)
        band = self._kerb(side) + side * (0.4 + (0.0 if direction == side else half) + rng.uniform(0.0, half))
        phi = _base(direction) + rng.normal(0.0, 0.1)
        return self._agent("walk", s, band, phi, rng.uniform(*DESIRED_SPEED["walk"]), direction, band=band)

    def _crosser(self, s: float) -> Optional[Agent]:
        rng = self.traffic_rng
        side = 1 if rng.random() < 0.5 else -1
        lateral = rng.uniform(self.road.left - 0.5, self.road.right + 0.5)
        phi = side * 0.5 * math.pi + rng.normal(0.0, 0.1)
        agent = self._agent("cross", s, lateral, phi, rng.uniform(*DESIRED_SPEED["cross"]), 0, side=side)
        parked = any(o.mode == "parked" and abs(o.s - s) < 4.0 for o in self.agents)  # it would walk through
        return agent if self._clears_ego(agent) and not parked else None

    def _clears_ego(self, agent: Agent) -> bool:
        """Whether a crossing pedestrian is out of the ego's lane (on the side it walks to) before
        the ego, at its top speed, can be within 25 m of it."""
        ahead = agent.s - self.ego.s
        if ahead < -10.0:
            return True
        lo = self.road.lane_center(self.ego_lane) - 0.5 * self.road.lane_width - 1.0
        hi = lo + self.road.lane_width + 2.0
        distance = hi - agent.lateral if agent.side > 0 else agent.lateral - lo
        return distance <= 0.0 or distance / agent.speed < (ahead - 25.0) / EGO_SPEED[1]

    def _footprint(self, s: float, lateral: float, phi: float, dims: Sequence[float], margin: float) -> np.ndarray:
        x, z = self.path.point(s, lateral)
        heading = float(self.path.heading(s)) + phi
        return bev_corners((float(x), 0.0, float(z)), dims, heading - 0.5 * math.pi, margin)

    def _add(self, agent: Optional[Agent]) -> None:
        """Keep a new road user unless it would overlap another or come close to the ego."""
        if agent is None:
            return
        feet = self._footprint(agent.s, agent.lateral, agent.phi, agent.dims, BEV_MARGIN)
        ego = self._footprint(self.ego.s - 1.2, self.ego.lateral, self.ego.phi, (1.5, 1.8, 4.5), 2.0)
        if footprints_overlap(feet, ego):
            return
        if any(footprints_overlap(feet, self._footprint(o.s, o.lateral, o.phi, o.dims, 0.0)) for o in self.agents):
            return
        agent.track_id = self.next_id
        self.next_id += 1
        self.agents.append(agent)
