"""A car's rear face rendered through a pinhole at known positions (tests of the box flow: its true
motion is known). Not a test module: test_box_flow and test_node_tracking import it."""
from __future__ import annotations

import cv2
import numpy as np

from rtm3d_core.tracking.box_flow import BoxFlowConfig

W, H = 640, 240
F, CX, CY = 500.0, 320.0, 120.0  # pinhole of the rendered images
P = np.array([[F, 0.0, CX, 0.0], [0.0, F, CY, 0.0], [0.0, 0.0, 1.0, 0.0]])
CAR = (1.5, 1.6, 3.9)  # h, w, l
AWAY = -np.pi / 2  # rotation_y of a car heading along +z: its rear face looks at the camera
FLAT = BoxFlowConfig(behind_face_m=0.0)  # the rendered car is a flat face on its box, not a car shape
TEXTURE_SEED = 7
SUPERSAMPLE = 4


def texture(seed: int = TEXTURE_SEED, size: int = 256) -> np.ndarray:
    """A car's rear as a blocky gray pattern (corners for the flow), the same for every frame."""
    rng = np.random.default_rng(seed)
    blocks = rng.integers(30, 220, (6, 6)).astype(np.uint8)
    return cv2.resize(blocks, (size, size), interpolation=cv2.INTER_NEAREST)


def face_rectangle(x: float, z: float, size=(CAR[1], CAR[0]), bottom: float = 1.6):
    """Pixel rectangle of a fronto-parallel face (width, height metres) at depth z, centred at lateral x,
    its lower edge ``bottom`` metres below the camera."""
    w, h = size
    return (CX + F * (x - 0.5 * w) / z, CY + F * (bottom - h) / z, CX + F * (x + 0.5 * w) / z, CY + F * bottom / z)


def render(x: float, z: float, noise_rng=None, background: int = 120, occluder=None) -> tuple:
    """The image of the car's rear face (its box's face at z - l / 2; x, z the box's bottom-face centre)
    and the face's 2D box; ``occluder`` (x, z) adds a 1 m x 1 m textured face of another seed there."""
    s = SUPERSAMPLE
    image = np.full((s * H, s * W), background, np.uint8)
    faces = [(face_rectangle(x, z - 0.5 * CAR[2]), texture())]
    if occluder is not None:
        faces.append((face_rectangle(*occluder, size=(1.0, 1.0), bottom=1.2), texture(99)))
    for (x0, y0, x1, y1), tex in faces:
        # Mapped at 4x the resolution, then averaged down (a camera integrates over its pixels).
        M = np.array([[s * (x1 - x0) / tex.shape[1], 0.0, s * x0], [0.0, s * (y1 - y0) / tex.shape[0], s * y0]])
        inside = cv2.warpAffine(np.full_like(tex, 255), M, (s * W, s * H), flags=cv2.INTER_NEAREST)
        drawn = cv2.warpAffine(tex, M, (s * W, s * H), flags=cv2.INTER_LINEAR)
        image = np.where(inside > 0, drawn, image).astype(np.uint8)
    image = cv2.resize(image, (W, H), interpolation=cv2.INTER_AREA)
    if noise_rng is not None:
        image = np.clip(image.astype(np.int16) + noise_rng.integers(-3, 4, image.shape), 0, 255).astype(np.uint8)
    return image, np.array(faces[0][0])


def box(x: float, z: float) -> tuple:
    """(location, dimensions, rotation_y) of the car whose face render() draws."""
    return np.array([x, 1.6, z]), np.array(CAR), AWAY
