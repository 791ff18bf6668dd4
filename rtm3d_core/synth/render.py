"""Rasterising a :class:`~rtm3d_core.synth.scene.Scene` for one camera with OpenCV polygons.

Boxes are solid: each visible face (back-face culled) and its decorations (lights, windows,
wheels...) is a convex quad in 3D, projected with the full 3x4 P and filled with
``cv2.fillConvexPoly``. Objects are painted back to front; the order comes from a separating line
between each pair of footprints (the one on the camera's side of it can only be in front), which,
unlike sorting by centre distance, is right for long cars next to pedestrians too. An object-id
buffer painted in the same order gives each object's visible pixel count for the occlusion labels.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Dict, List, Optional, Sequence, Tuple

import cv2
import numpy as np

from rtm3d_core.core.geometry import box_keypoints, project_points
from .camera import camera_center, level_to_camera
from .scene import Building, Color, Scene, SceneObject, bev_corners, separating_axis

NEAR = 0.3  # metres; polygons are cut at this camera depth before projection
_SHIFT = 4  # sub-pixel bits for cv2.fillConvexPoly
_SCALE = float(1 << _SHIFT)
_MAX_COORD = 2.0e5  # pixels; keeps shifted int32 coordinates far from overflow
_WHITE: Color = (255, 255, 255)

# Faces as corner indices (a, b, c, d): a->b is the bottom edge (s axis), d sits above a (t axis).
# Sides and the top run from the back (s or t = 0) to the front, so decorations can mark the front.
FACES: Dict[str, Tuple[int, int, int, int]] = {
    "front": (0, 1, 5, 4),
    "back": (2, 3, 7, 6),
    "left": (3, 0, 4, 7),  # object +z side
    "right": (2, 1, 5, 6),  # object -z side
    "top": (7, 6, 5, 4),
}
# A decoration: (face, s0, s1, t0, t1, colour, emissive). Emissive ones (lamps) skip the shading.
Decoration = Tuple[str, float, float, float, float, Color, bool]


@dataclass(frozen=True)
class RenderedView:
    """One camera's image and, when asked for, per-object pixel counts (same order as the scene's
    objects): ``visible`` after occlusion, ``alone`` if the object were the only one."""

    image: np.ndarray
    visible: Optional[np.ndarray] = None
    alone: Optional[np.ndarray] = None
    ids: Optional[np.ndarray] = None  # object-id buffer, 0 = background, k+1 = object k


def _scale(c: Color, k: float) -> Color:
    return tuple(int(min(255, max(0, round(v * k)))) for v in c)


def _mix(a: Color, b: Color, t: float) -> Color:
    return tuple(int(round(x * (1 - t) + y * t)) for x, y in zip(a, b))


def _contrast(c: Color) -> Color:
    return (30, 30, 30) if sum(c) > 330 else (200, 200, 200)


def car_decorations(colors: Dict[str, Color]) -> List[Decoration]:
    """Bright front with headlights, darker back with red tail lights, sides with windows, a stripe
    and an amber marker at the front end, a windscreen at the front of the roof."""
    body = colors["body"]
    glass = (70, 60, 55)
    d: List[Decoration] = [
        ("front", 0, 1, 0, 1, _mix(body, _WHITE, 0.35), False),
        ("front", 0.06, 0.94, 0.62, 0.96, (150, 125, 100), False),
        ("front", 0.30, 0.70, 0.12, 0.36, (45, 45, 45), False),
        ("back", 0, 1, 0, 1, _scale(body, 0.7), False),
        ("back", 0.08, 0.92, 0.62, 0.95, (55, 45, 40), False),
        ("back", 0.38, 0.62, 0.16, 0.32, (210, 210, 210), False),
        ("top", 0, 1, 0, 1, body, False),
        ("top", 0.08, 0.92, 0.62, 0.88, (90, 75, 65), False),
        ("top", 0.10, 0.90, 0.08, 0.22, glass, False),
    ]
    for s0, s1 in ((0.05, 0.25), (0.75, 0.95)):
        d.append(("front", s0, s1, 0.36, 0.54, (225, 245, 255), True))
        d.append(("back", s0 - 0.01, s1 + 0.01, 0.40, 0.58, (40, 30, 215), True))
    for side in ("left", "right"):
        d += [
            (side, 0, 1, 0, 1, body, False),
            (side, 0.18, 0.72, 0.58, 0.92, glass, False),
            (side, 0.03, 0.97, 0.44, 0.50, _contrast(body), False),
            (side, 0.08, 0.26, 0.0, 0.30, (25, 25, 25), False),
            (side, 0.74, 0.92, 0.0, 0.30, (25, 25, 25), False),
            (side, 0.93, 0.99, 0.40, 0.50, (0, 150, 255), True),
            (side, 0.01, 0.07, 0.40, 0.50, (30, 30, 200), True),
        ]
    return d


def pedestrian_decorations(colors: Dict[str, Color]) -> List[Decoration]:
    """Front: face and a white chest mark; back: hair and a dark backpack; sides: a face profile
    at the front end."""
    torso, legs, skin, hair = colors["torso"], colors["legs"], colors["skin"], colors["hair"]
    d: List[Decoration] = [
        ("front", 0.28, 0.72, 0.86, 1.0, skin, False),
        ("front", 0.30, 0.70, 0.62, 0.74, (240, 250, 250), True),
        ("back", 0.28, 0.72, 0.86, 1.0, hair, False),
        ("back", 0.20, 0.80, 0.55, 0.80, (45, 50, 55), False),
        ("top", 0, 1, 0, 1, hair, False),
    ]
    for face in ("front", "back", "left", "right"):
        d.insert(0, (face, 0, 1, 0, 0.47, legs, False))
        d.insert(0, (face, 0, 1, 0, 1, torso, False))
    for side in ("left", "right"):
        d += [
            (side, 0.35, 0.65, 0.50, 0.80, _scale(torso, 0.75), False),
            (side, 0.20, 0.72, 0.86, 1.0, hair, False),
            (side, 0.72, 0.88, 0.86, 0.97, skin, False),
        ]
    return d


def cyclist_decorations(colors: Dict[str, Color]) -> List[Decoration]:
    """Sides: two wheels, frame and rider; front: light jersey, handlebar, face and a white lamp;
    back: dark jersey, backpack and a red reflector."""
    torso, bike, skin, helmet = colors["torso"], colors["bike"], colors["skin"], colors["helmet"]
    base = _mix(bike, (128, 128, 128), 0.5)
    d: List[Decoration] = []
    for face in FACES:
        d.append((face, 0, 1, 0, 1, base, False))
    d += [
        ("front", 0.0, 1.0, 0.40, 0.84, _mix(torso, _WHITE, 0.3), False),
        ("front", 0.05, 0.95, 0.44, 0.52, (235, 240, 240), False),  # handlebar band
        ("front", 0.30, 0.70, 0.84, 0.97, skin, False),
        ("front", 0.25, 0.75, 0.93, 1.0, helmet, False),
        ("front", 0.42, 0.58, 0.0, 0.36, (25, 25, 25), False),
        ("front", 0.34, 0.66, 0.28, 0.40, (220, 250, 255), True),
        ("back", 0.15, 0.85, 0.50, 0.84, _scale(torso, 0.55), False),
        ("back", 0.25, 0.75, 0.55, 0.80, (40, 45, 50), False),  # backpack
        ("back", 0.30, 0.70, 0.84, 1.0, helmet, False),
        ("back", 0.42, 0.58, 0.0, 0.36, (25, 25, 25), False),
        ("back", 0.38, 0.62, 0.30, 0.40, (30, 30, 220), True),
        ("top", 0.30, 0.70, 0.45, 0.62, helmet, False),
    ]
    for side in ("left", "right"):
        d += [
            (side, 0.0, 0.36, 0.0, 0.38, (25, 25, 25), False),
            (side, 0.64, 1.0, 0.0, 0.38, (25, 25, 25), False),
            (side, 0.30, 0.70, 0.30, 0.36, bike, False),
            (side, 0.40, 0.60, 0.28, 0.50, (40, 40, 40), False),
            (side, 0.30, 0.62, 0.50, 0.82, torso, False),
            (side, 0.42, 0.64, 0.84, 0.98, helmet, False),
            (side, 0.64, 0.70, 0.84, 0.94, skin, False),
        ]
    return d


_DECORATIONS = {"Car": car_decorations, "Pedestrian": pedestrian_decorations, "Cyclist": cyclist_decorations}


def clip_near(poly: np.ndarray, near: float = NEAR) -> np.ndarray:
    """The part of a planar convex polygon [k, 3] with camera z >= near (Sutherland-Hodgman, one
    plane); may come back with fewer than 3 points."""
    z = poly[:, 2]
    if (z >= near).all():
        return poly
    out: List[np.ndarray] = []
    for k in range(len(poly)):
        a, b = poly[k], poly[(k + 1) % len(poly)]
        if a[2] >= near:
            out.append(a)
        if (a[2] - near) * (b[2] - near) < 0:
            out.append(a + (near - a[2]) / (b[2] - a[2]) * (b - a))
    return np.array(out).reshape(-1, 3)


def _pixels(P: np.ndarray, points: np.ndarray) -> np.ndarray:
    uv, _ = project_points(P, points)
    return np.round(np.clip(uv, -_MAX_COORD, _MAX_COORD) * _SCALE).astype(np.int32)


def to_pixels(P: np.ndarray, quads: np.ndarray) -> List[Optional[np.ndarray]]:
    """Near-clip and project 3D quads [M, 4, 3] to shifted int32 pixel polygons for
    cv2.fillConvexPoly (None where nothing is in front of the camera). Quads wholly in front of the
    near plane (nearly all) are projected in one batch."""
    if len(quads) == 0:
        return []
    in_front = quads[:, :, 2].min(axis=1) >= NEAR
    out: List[Optional[np.ndarray]] = [None] * len(quads)
    index = np.flatnonzero(in_front)
    if len(index):
        for k, pts in zip(index.tolist(), _pixels(P, quads[index])):
            out[k] = pts
    for k in np.flatnonzero(~in_front).tolist():
        poly = clip_near(quads[k])
        if len(poly) >= 3:
            out[k] = _pixels(P, poly)
    return out


@dataclass(frozen=True)
class Quads:
    """Planar 3D quads [M, 4, 3] and their BGR colours, in drawing order."""

    points: np.ndarray
    colors: List[List[int]]

    def __len__(self) -> int:
        return len(self.points)


@dataclass(frozen=True)
class ObjectQuads:
    """An object's corners [9, 3], its face normals [5, 3] (FACE_NAMES order), and all its face
    and decoration quads with the face each lies on (the renderer culls faces per camera)."""

    corners: np.ndarray
    normals: np.ndarray
    face: np.ndarray
    quads: Quads


@dataclass(frozen=True)
class PreparedScene:
    """The camera-independent part of rendering, built once and shared by the left and right view."""

    scene: Scene
    backdrop: Quads
    objects: Tuple[ObjectQuads, ...]


FACE_NAMES: Tuple[str, ...] = tuple(FACES)
_FACE_CORNERS = np.array([FACES[f] for f in FACE_NAMES])  # [5, 4]


def _haze_colors(colors: np.ndarray, distance: np.ndarray, scene: Scene) -> List[List[int]]:
    # Aerial perspective: far things fade towards the horizon colour.
    t = (0.6 * (1.0 - np.exp(-np.asarray(distance, float) / 250.0)))[..., None]
    mixed = (1.0 - t) * np.asarray(colors, float) + t * np.asarray(scene.sky_horizon, float)
    return np.clip(np.round(mixed), 0, 255).astype(int).tolist()


def _rect_on_faces(a: np.ndarray, u: np.ndarray, v: np.ndarray, st: np.ndarray) -> np.ndarray:
    """Quads [K, 4, 3] spanning s0..s1 x t0..t1 (st [K, 4]) of parallelograms a + s u + t v."""
    s0, s1, t0, t1 = (st[:, k, None] for k in range(4))
    return np.stack([a + s0 * u + t0 * v, a + s1 * u + t0 * v, a + s1 * u + t1 * v, a + s0 * u + t1 * v], axis=1)


def object_quads(obj: SceneObject, scene: Scene) -> ObjectQuads:
    """All face and decoration quads of an object, Lambert-shaded (emissive lamps are not)."""
    corners = box_keypoints(np.asarray(obj.location), np.asarray(obj.dimensions), obj.rotation_y)[0]
    decorations = _DECORATIONS[obj.type](obj.colors)
    face = np.array([FACE_NAMES.index(d[0]) for d in decorations])
    st = np.array([d[1:5] for d in decorations], dtype=np.float64)
    base = np.array([d[5] for d in decorations], dtype=np.float64)
    emissive = np.array([d[6] for d in decorations], dtype=bool)
    a = corners[_FACE_CORNERS[:, 0]]
    u, v = corners[_FACE_CORNERS[:, 1]] - a, corners[_FACE_CORNERS[:, 3]] - a
    forward, left, up = (corners[0] - corners[3], corners[0] - corners[1], corners[4] - corners[0])
    normals = np.stack([forward, -forward, left, -left, up])
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    assert FACE_NAMES == ("front", "back", "left", "right", "top")
    shade = 0.55 + 0.55 * np.clip(normals @ np.asarray(scene.sun), 0.0, None)  # ambient floor + diffuse
    gain = np.where(emissive, 1.0, shade[face])
    colors = _haze_colors(np.clip(base * gain[:, None], 0, 255), np.full(len(face), np.linalg.norm(corners[8])), scene)
    return ObjectQuads(corners, normals, face, Quads(_rect_on_faces(a[face], u[face], v[face], st), colors))


def paint_order(objects: Sequence[SceneObject], eye: np.ndarray) -> List[int]:
    """Indices back to front. Object i must be painted after j if the camera is on i's side of a
    line separating their footprints; ties (and any cycle) fall back to distance, farthest first."""
    n = len(objects)
    feet = [bev_corners(o.location, o.dimensions, o.rotation_y) for o in objects]
    eye_xz = np.asarray(eye)[[0, 2]]
    distance = [float(np.linalg.norm(np.asarray(o.location)[[0, 2]] - eye_xz)) for o in objects]
    after: List[set] = [set() for _ in range(n)]  # after[i]: objects that i must be painted after
    for i in range(n):
        for j in range(i + 1, n):
            sep = separating_axis(feet[i], feet[j])
            if sep is None:
                continue
            axis, mid = sep
            side_eye = float(eye_xz @ axis) - mid
            side_i = float(feet[i].mean(axis=0) @ axis) - mid
            if abs(side_eye) < 1e-9:
                continue
            if side_eye * side_i > 0:
                after[i].add(j)
            else:
                after[j].add(i)
    order: List[int] = []
    remaining = set(range(n))
    while remaining:
        ready = [i for i in remaining if not (after[i] & remaining)]
        pool = ready if ready else list(remaining)  # a cycle: break it by distance
        pick = max(pool, key=lambda i: (distance[i], -i))
        order.append(pick)
        remaining.remove(pick)
    return order


def _ground_quads(scene: Scene, lateral: np.ndarray, along: np.ndarray) -> np.ndarray:
    """Quads [M, 4, 3] on the ground from road-coordinate spans lateral [M, 2], along [M, 2]."""
    lateral, along = np.asarray(lateral, float).reshape(-1, 2), np.asarray(along, float).reshape(-1, 2)
    lat = lateral[:, [0, 1, 1, 0]]
    alo = along[:, [0, 0, 1, 1]]
    xz = scene.road.to_camera(lat, alo)
    level = np.stack([xz[..., 0], np.full(lat.shape, scene.camera_height), xz[..., 1]], axis=-1)
    return level_to_camera(level, scene.pitch_deg)


def _facade_quads(scene: Scene, lateral: float, along: np.ndarray, heights: np.ndarray) -> np.ndarray:
    """Vertical quads [M, 4, 3] at a lateral offset: along [M, 2] by heights above ground [M, 2]."""
    along, heights = np.asarray(along, float).reshape(-1, 2), np.asarray(heights, float).reshape(-1, 2)
    alo = along[:, [0, 1, 1, 0]]
    xz = scene.road.to_camera(np.full(alo.shape, lateral), alo)
    y = scene.camera_height - heights[:, [0, 0, 1, 1]]
    return level_to_camera(np.stack([xz[..., 0], y, xz[..., 1]], axis=-1), scene.pitch_deg)


def _building_quads(b: Building, scene: Scene) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(quads, colours, distances) of a facade and its grid of windows."""
    floor_h = b.height / (b.floors + 0.3)
    step = (b.along[1] - b.along[0]) / b.windows_per_floor
    a0 = b.along[0] + (np.arange(b.windows_per_floor) + 0.25) * step
    y0 = 0.3 * floor_h + np.arange(b.floors) * floor_h + 0.9
    a_grid, y_grid = np.meshgrid(a0, y0)
    windows = _facade_quads(scene, b.lateral, np.stack([a_grid.ravel(), a_grid.ravel() + 0.5 * step], 1),
                            np.stack([y_grid.ravel(), y_grid.ravel() + 1.3], 1))
    facade = _facade_quads(scene, b.lateral, np.array(b.along), np.array([0.0, b.height]))
    quads = np.concatenate([facade, windows])
    colors = np.array([b.color] + [b.window_color] * len(windows), float)
    mid = 0.5 * (b.along[0] + b.along[1])
    return quads, colors, np.full(len(quads), np.hypot(b.lateral, max(mid, 1.0)))


def backdrop_quads(scene: Scene) -> Quads:
    """Sidewalks, road (in pieces so each gets its own haze), lane marks, facades, contact shadows."""
    road = scene.road
    spans = road.split_along(np.array([(-5.0, 15.0), (15.0, 35.0), (35.0, 70.0), (70.0, 140.0), (140.0, 600.0)]))
    solid = road.split_along(np.array([(-5.0, 300.0)]))  # the along span of a solid line
    parts: List[Tuple[np.ndarray, np.ndarray, np.ndarray]] = []
    strips = ((road.left - road.sidewalk, road.left, scene.sidewalk_color),
              (road.right, road.right + road.sidewalk, scene.sidewalk_color),
              (road.left, road.right, scene.asphalt_color))
    for l0, l1, color in strips:
        quads = _ground_quads(scene, np.tile([l0, l1], (len(spans), 1)), spans)
        parts.append((quads, np.tile(color, (len(spans), 1)), spans.mean(axis=1)))
    marks_lat: List[Tuple[float, float]] = []
    marks_along: List[Tuple[float, float]] = []
    for edge in (road.left + 0.3, road.right - 0.3):  # solid edge lines
        for a0, a1 in solid.tolist():
            marks_lat.append((edge - 0.08, edge + 0.08))
            marks_along.append((a0, a1))
    for lane in range(1, road.lanes):  # the line between directions solid, the others dashed
        x = road.left + lane * road.lane_width
        if lane == road.oncoming_lanes:
            for a0, a1 in solid.tolist():
                marks_lat.append((x - 0.1, x + 0.1))
                marks_along.append((a0, a1))
            continue
        for a0 in np.arange(-4.0, 150.0, 12.0):  # 3 m dash, 9 m gap
            marks_lat.append((x - 0.07, x + 0.07))
            marks_along.append((a0, a0 + 3.0))
    marks = _ground_quads(scene, np.array(marks_lat), np.array(marks_along))
    parts.append((marks, np.tile((225, 228, 230), (len(marks), 1)), np.zeros(len(marks))))
    for b in sorted(scene.buildings, key=lambda b: -abs(b.lateral)):  # far facades first
        parts.append(_building_quads(b, scene))
    if scene.objects:  # contact shadows keep boxes visibly standing on the ground
        feet = np.stack([bev_corners(o.location, o.dimensions, o.rotation_y, 0.12) for o in scene.objects])
        y = np.array([o.location[1] for o in scene.objects])[:, None].repeat(4, 1)
        shadows = np.stack([feet[..., 0], y, feet[..., 1]], axis=-1)
        parts.append((shadows, np.tile(np.asarray(scene.asphalt_color) * 0.45, (len(shadows), 1)),
                      np.zeros(len(shadows))))
    quads = np.concatenate([p[0] for p in parts])
    colors = _haze_colors(np.concatenate([p[1] for p in parts]), np.concatenate([p[2] for p in parts]), scene)
    return Quads(quads, colors)


def prepare_scene(scene: Scene) -> PreparedScene:
    return PreparedScene(scene, backdrop_quads(scene), tuple(object_quads(o, scene) for o in scene.objects))


def _sky_and_ground(scene: Scene, P: np.ndarray, image_size: Tuple[int, int]) -> np.ndarray:
    """Sky gradient above the horizon, hazy ground below (one colour per row)."""
    w, h = image_size
    rows = np.arange(h, dtype=np.float64)
    if scene.pitch_deg == 0.0:
        horizon = P[1, 2] / P[2, 2]  # image row of points at infinity straight ahead
        depth = P[1, 1] * scene.camera_height / np.maximum(rows - horizon, 1e-3)  # flat ground
    else:
        ahead = level_to_camera(np.array([0.0, 0.0, 1.0]), scene.pitch_deg)
        horizon = (P[1, :3] @ ahead) / (P[2, :3] @ ahead)
        # Each row's ray (through the principal column) in the level frame, met with the ground.
        ray = np.stack([np.zeros(h), (rows - P[1, 2] / P[2, 2]) / P[1, 1], np.ones(h)], axis=-1)
        level = level_to_camera(ray, -scene.pitch_deg)
        depth = scene.camera_height * level[:, 2] / np.maximum(level[:, 1], 1e-6)
    t_sky = np.clip(rows / max(horizon, 1.0), 0.0, 1.0)[:, None]
    sky = (1 - t_sky) * np.array(scene.sky_top) + t_sky * np.array(scene.sky_horizon)
    haze = 0.6 * (1 - np.exp(-depth / 250.0))[:, None]
    ground = (1 - haze) * np.array(scene.ground_color) + haze * np.array(scene.sky_horizon)
    column = np.where((rows > horizon)[:, None], ground, sky).astype(np.uint8)[:, None, :]
    # Widening one column with cv2.resize is ~10x faster than a numpy broadcast assignment.
    return cv2.resize(column, (w, h), interpolation=cv2.INTER_NEAREST)


def _fill_quads(image: np.ndarray, P: np.ndarray, quads: Quads,
                select: Optional[np.ndarray] = None) -> List[np.ndarray]:
    """Fill (anti-aliased) the selected quads in order; return their pixel polygons."""
    points = quads.points if select is None else quads.points[select]
    colors = quads.colors if select is None else [quads.colors[k] for k in np.flatnonzero(select)]
    drawn: List[np.ndarray] = []
    for pts, color in zip(to_pixels(P, points), colors):
        if pts is not None:
            cv2.fillConvexPoly(image, pts, color, cv2.LINE_AA, _SHIFT)
            drawn.append(pts)
    return drawn


def _add_texture(image: np.ndarray, rng: np.random.Generator,
                 noise_rng: Optional[np.random.Generator] = None) -> np.ndarray:
    """Low-frequency brightness variation plus sensor noise, so regions are not flat colours; the
    noise comes from ``noise_rng`` when given (a drive keeps the brightness pattern, not the noise)."""
    h, w = image.shape[:2]
    low = rng.random((h // 24 + 2, w // 24 + 2), dtype=np.float32)
    gain = (118.0 + 20.0 * cv2.resize(low, (w, h), interpolation=cv2.INTER_LINEAR)).astype(np.uint8)
    image = cv2.multiply(image, cv2.merge([gain, gain, gain]), scale=1.0 / 128.0)
    image = cv2.GaussianBlur(image, (3, 3), 0)  # soften the polygon edges a little, as optics do
    # Luminance noise from raw random bytes: a third of the cost of per-channel integers.
    noise = np.frombuffer((rng if noise_rng is None else noise_rng).bytes(h * w), np.uint8).reshape(h, w) & 7
    return cv2.subtract(cv2.add(image, cv2.merge([noise, noise, noise])), (4, 4, 4, 0))


def render_view(scene: Scene, P: np.ndarray, image_size: Tuple[int, int], rng: np.random.Generator,
                with_ids: bool = False, prepared: Optional[PreparedScene] = None,
                noise_rng: Optional[np.random.Generator] = None) -> RenderedView:
    """The scene seen through P (3x4) at image_size (w, h); ``with_ids`` also counts each object's
    visible and stand-alone pixels (for the occlusion label). Pass ``prepared`` (from
    :func:`prepare_scene`) to share the camera-independent work between views. The texture is drawn
    from ``rng``, its sensor noise from ``noise_rng`` if given (else from ``rng`` too)."""
    P = np.asarray(P, dtype=np.float64)
    prepared = prepare_scene(scene) if prepared is None else prepared
    w, h = image_size
    eye = camera_center(P)
    image = _sky_and_ground(scene, P, image_size)
    _fill_quads(image, P, prepared.backdrop)
    n = len(scene.objects)
    ids = np.zeros((h, w), np.uint8 if n < 255 else np.uint16) if with_ids else None
    alone = np.zeros(n, np.int64)
    for i in paint_order(scene.objects, eye):
        obj = prepared.objects[i]
        centers = obj.corners[_FACE_CORNERS].mean(axis=1)
        facing = np.einsum("fk,fk->f", obj.normals, eye - centers) > 0.0  # back-face culling
        drawn = _fill_quads(image, P, obj.quads, facing[obj.face])
        if ids is not None:
            alone[i] = _silhouette(ids, drawn, i + 1)
    image = _add_texture(image, rng, noise_rng)
    if ids is None:
        return RenderedView(image)
    visible = np.bincount(ids.ravel(), minlength=n + 1)[1:].astype(np.int64)
    return RenderedView(image, visible, alone, ids)


def _silhouette(ids: np.ndarray, polys: List[np.ndarray], value: int) -> int:
    """Paint the object's outline (hull of its visible faces) into ``ids``; return the number of
    image pixels it covers on its own (filled again into a mask the size of its bounding box)."""
    if not polys:
        return 0
    hull = cv2.convexHull(np.concatenate(polys).reshape(-1, 1, 2))
    cv2.fillConvexPoly(ids, hull, value, cv2.LINE_8, _SHIFT)
    h, w = ids.shape
    lo = np.floor(hull.reshape(-1, 2).min(axis=0) / _SCALE).astype(int)
    hi = np.ceil(hull.reshape(-1, 2).max(axis=0) / _SCALE).astype(int) + 1
    x0, y0 = max(lo[0], 0), max(lo[1], 0)
    x1, y1 = min(hi[0], w), min(hi[1], h)
    if x1 <= x0 or y1 <= y0:
        return 0
    mask = np.zeros((y1 - y0, x1 - x0), np.uint8)
    offset = np.array([x0, y0], np.int32) * int(_SCALE)
    cv2.fillConvexPoly(mask, hull - offset, 1, cv2.LINE_8, _SHIFT)
    return int(np.count_nonzero(mask))
