"""``sensor_msgs/Image`` and ``sensor_msgs/CompressedImage`` <-> BGR ``numpy`` images.

The detector wants one thing, an ``H x W x 3`` ``uint8`` BGR image; cameras deliver many encodings,
so :func:`image_to_bgr` normalises them as ``cv_bridge.imgmsg_to_cv2(msg, "bgr8")`` would, without
cv_bridge (not a pip wheel). The encodings and their conversions are listed in the README ("Image
encodings") and at :func:`image_to_bgr`; anything else raises :class:`ImageConversionError`.
"""
from __future__ import annotations

import array
from typing import Callable, Dict, NamedTuple, Optional, Union

import cv2
import numpy as np
from sensor_msgs.msg import CompressedImage, Image
from std_msgs.msg import Header

from .common import copy_header

__all__ = [
    "ImageConversionError",
    "SUPPORTED_ENCODINGS",
    "image_to_bgr",
    "bgr_to_image_msg",
]


class ImageConversionError(ValueError):
    """An image message that cannot be turned into a BGR image (encoding, sizes or bytes)."""


class _Layout(NamedTuple):
    channels: int  # samples per pixel in the buffer
    depth: int  # bytes per sample
    to_bgr: Callable[[np.ndarray, bool], np.ndarray]  # (H x W x channels uint8 view, big-endian) -> BGR


def _copy(px: np.ndarray, _be: bool) -> np.ndarray:
    return px.copy()  # copying a strided view gives a C-contiguous array


def _cvt(code: int) -> Callable[[np.ndarray, bool], np.ndarray]:
    def convert(px: np.ndarray, _be: bool) -> np.ndarray:
        src = px[..., 0] if px.shape[-1] == 1 else px
        return cv2.cvtColor(src, code)

    return convert


def _mono16(px: np.ndarray, big_endian: bool) -> np.ndarray:
    # px is H x W x 2 bytes per pixel; the high byte is byte 0 of a big-endian sample, 1 otherwise.
    high = px[..., 0 if big_endian else 1]
    return cv2.cvtColor(high, cv2.COLOR_GRAY2BGR)


# ROS pattern (first 2x2 block) -> OpenCV code (named after the block at (1, 1)).
_BAYER = {
    "bayer_rggb8": cv2.COLOR_BayerBG2BGR,
    "bayer_bggr8": cv2.COLOR_BayerRG2BGR,
    "bayer_gbrg8": cv2.COLOR_BayerGR2BGR,
    "bayer_grbg8": cv2.COLOR_BayerGB2BGR,
}

_LAYOUTS: Dict[str, _Layout] = {
    "bgr8": _Layout(3, 1, _copy),
    "8uc3": _Layout(3, 1, _copy),
    "rgb8": _Layout(3, 1, _cvt(cv2.COLOR_RGB2BGR)),
    "bgra8": _Layout(4, 1, _cvt(cv2.COLOR_BGRA2BGR)),
    "rgba8": _Layout(4, 1, _cvt(cv2.COLOR_RGBA2BGR)),
    "mono8": _Layout(1, 1, _cvt(cv2.COLOR_GRAY2BGR)),
    "8uc1": _Layout(1, 1, _cvt(cv2.COLOR_GRAY2BGR)),
    "mono16": _Layout(1, 2, _mono16),
    "16uc1": _Layout(1, 2, _mono16),
    "yuv422": _Layout(2, 1, _cvt(cv2.COLOR_YUV2BGR_UYVY)),
    "yuv422_yuy2": _Layout(2, 1, _cvt(cv2.COLOR_YUV2BGR_YUY2)),
    **{name: _Layout(1, 1, _cvt(code)) for name, code in _BAYER.items()},
}
SUPPORTED_ENCODINGS = tuple(sorted(_LAYOUTS))


def _as_bytes(data) -> np.ndarray:
    """A flat uint8 view of a message's ``data`` (array.array('B') from rclpy, bytes, or a list)."""
    try:
        return np.frombuffer(data, dtype=np.uint8)
    except (TypeError, ValueError, BufferError):
        pass
    try:
        return np.asarray(data, dtype=np.uint8).reshape(-1)
    except (TypeError, ValueError, OverflowError) as exc:
        raise ImageConversionError(f"image data is not a byte buffer ({type(data).__name__})") from exc


def _raw_to_bgr(msg: Image, copy: bool) -> np.ndarray:
    encoding = str(msg.encoding)
    layout = _LAYOUTS.get(encoding.strip().lower())
    if layout is None:
        raise ImageConversionError(
            f"unsupported image encoding {encoding!r} (supported: {', '.join(SUPPORTED_ENCODINGS)})"
        )
    width, height, step = int(msg.width), int(msg.height), int(msg.step)
    where = f"{encoding} image {width}x{height}, step {step}"
    if width <= 0 or height <= 0:
        raise ImageConversionError(f"{where}: zero-sized image")
    row_bytes = width * layout.channels * layout.depth
    if step < row_bytes:
        raise ImageConversionError(f"{where}: step is smaller than width x {layout.channels * layout.depth} "
                                   f"bytes per pixel = {row_bytes}")
    data = _as_bytes(msg.data)
    needed = step * height
    if data.size < needed:
        raise ImageConversionError(f"{where}: data has {data.size} bytes, step x height needs {needed}")
    if layout.channels == 2 and width % 2:
        raise ImageConversionError(f"{where}: YUV 4:2:2 needs an even width (pixel pairs share U/V)")
    # H x step rows, cut to the pixels, split into samples: all views, no copy yet.
    px = data[:needed].reshape(height, step)[:, :row_bytes]
    px = px.reshape(height, width, layout.channels * layout.depth)
    big_endian = bool(msg.is_bigendian)
    if not copy and layout.to_bgr is _copy:
        return px  # a view into msg.data: cheapest, but it aliases the message
    try:
        out = layout.to_bgr(px, big_endian)
    except cv2.error as exc:  # OpenCV's own size checks, reported on one line
        first = str(exc).strip().splitlines()[-1] if str(exc).strip() else "OpenCV error"
        raise ImageConversionError(f"{where}: OpenCV could not convert it: {first}") from exc
    return out


_CODECS = ("jpeg", "jpg", "png")


def _compressed_to_bgr(msg: CompressedImage) -> np.ndarray:
    fmt = str(msg.format)
    lowered = fmt.lower()
    if "compresseddepth" in lowered:
        raise ImageConversionError(f"compressed format {fmt!r} is a depth image, not a colour one")
    if lowered.strip() and not any(codec in lowered for codec in _CODECS):
        raise ImageConversionError(f"unsupported compressed format {fmt!r} (supported: jpeg, png)")
    data = _as_bytes(msg.data)
    if data.size == 0:
        raise ImageConversionError(f"compressed image ({fmt!r}) has no data")
    try:
        out = cv2.imdecode(data, cv2.IMREAD_COLOR)
    except cv2.error as exc:
        out = None
        cause: Optional[BaseException] = exc
    else:
        cause = None
    if out is None or out.ndim != 3 or out.shape[2] != 3 or out.size == 0:
        raise ImageConversionError(
            f"could not decode {data.size} bytes of compressed image (format {fmt!r})"
        ) from cause
    return out


def image_to_bgr(msg: Union[Image, CompressedImage], copy: bool = True) -> np.ndarray:
    """The message's picture as a ``uint8`` ``H x W x 3`` BGR array.

    Accepts ``sensor_msgs/Image`` in (case-insensitive) ``bgr8``, ``8UC3`` (BGR by OpenCV's
    convention), ``rgb8``, ``bgra8``, ``rgba8`` (alpha dropped), ``mono8``/``8UC1`` (grey, replicated),
    ``mono16``/``16UC1`` (the high byte: ``value >> 8``, read straight from the buffer by
    ``is_bigendian``; millimetre depth images come out dark, the honest linear mapping), the four
    ``bayer_*8`` patterns (ROS names the first 2x2 block, OpenCV the block at (1, 1): ROS ``rggb`` is
    OpenCV ``BayerBG``, as in cv_bridge), ``yuv422`` (UYVY) and ``yuv422_yuy2`` (YUYV, BT.601; even
    width). Rows are read through ``step`` (padding works; a ``data`` tail beyond ``step * height``
    is ignored, some drivers over-allocate). ``sensor_msgs/CompressedImage`` is decoded with
    ``cv2.imdecode`` (``format`` like ``"jpeg"``, ``"png"``, ``"bgr8; jpeg compressed bgr8"``, or
    empty: imdecode sniffs the bytes); ``compressedDepth`` and other codecs are rejected. The result
    is a fresh C-contiguous array unless ``copy=False``
    and the message is already ``bgr8``/``8UC3``: then a (strided, if rows are padded) view into
    ``msg.data`` is returned to save the copy; only use that if nobody edits either side.

    Raises :class:`ImageConversionError` (a ``ValueError``) with a one-line reason for any message
    it cannot convert, and ``TypeError`` for something that is not an image message at all.
    """
    if hasattr(msg, "format") and hasattr(msg, "data") and not hasattr(msg, "encoding"):
        return _compressed_to_bgr(msg)
    if not all(hasattr(msg, f) for f in ("encoding", "width", "height", "step", "data", "is_bigendian")):
        raise TypeError(f"expected sensor_msgs/Image or CompressedImage, got {type(msg).__name__}")
    return _raw_to_bgr(msg, copy)


_OUT_CHANNELS = {"bgr8": 3, "rgb8": 3, "mono8": 1}


def bgr_to_image_msg(image: np.ndarray, header: Optional[Header] = None, encoding: str = "bgr8") -> Image:
    """A ``sensor_msgs/Image`` of a BGR (``H x W x 3``) or grey (``H x W``) ``uint8`` array.

    ``encoding`` is the encoding of the *message*: ``bgr8`` (default), ``rgb8`` (channels swapped) or
    ``mono8`` (converted to grey). Rows are unpadded (``step = width x channels``). The header is
    copied. The bytes go into an ``array.array('B')`` in one copy: assigning ``bytes`` to
    ``Image.data`` would make rclpy's setter check each byte in Python.
    """
    image = np.asarray(image)
    if image.dtype != np.uint8:
        raise ImageConversionError(f"bgr_to_image_msg needs uint8 pixels, got {image.dtype}")
    if image.ndim == 3 and image.shape[2] == 1:
        image = image[..., 0]
    if not (image.ndim == 2 or (image.ndim == 3 and image.shape[2] == 3)):
        raise ImageConversionError(
            f"bgr_to_image_msg needs H x W x 3 (BGR) or H x W, got shape {image.shape}"
        )
    if image.shape[0] == 0 or image.shape[1] == 0:
        raise ImageConversionError(f"bgr_to_image_msg got a zero-sized image {image.shape}")
    target = encoding.strip().lower()
    if target not in _OUT_CHANNELS:
        raise ImageConversionError(f"bgr_to_image_msg cannot write encoding {encoding!r} (bgr8, rgb8, mono8)")
    if image.ndim == 2:
        out = image if target == "mono8" else cv2.cvtColor(image, cv2.COLOR_GRAY2BGR if target == "bgr8"
                                                              else cv2.COLOR_GRAY2RGB)
    elif target == "bgr8":
        out = image
    elif target == "rgb8":
        out = cv2.cvtColor(image, cv2.COLOR_BGR2RGB)
    else:
        out = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
    out = np.ascontiguousarray(out)
    msg = Image()
    msg.header = copy_header(header)
    msg.height, msg.width = int(out.shape[0]), int(out.shape[1])
    msg.encoding = target
    msg.is_bigendian = 0
    msg.step = int(out.shape[1] * _OUT_CHANNELS[target])
    buf = array.array("B")
    buf.frombytes(out.data)
    msg.data = buf
    return msg
