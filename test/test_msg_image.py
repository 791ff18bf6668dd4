"""Image / CompressedImage -> BGR: every encoding against hand-built pixels, bad inputs, fuzzing.

Messages are the real sensor_msgs classes, built by hand (no DDS)."""
from __future__ import annotations

import array
import time
from typing import Optional

import cv2
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from sensor_msgs.msg import CompressedImage, Image
from std_msgs.msg import Header

from msg_adapters import SUPPORTED_ENCODINGS, ImageConversionError, bgr_to_image_msg, image_to_bgr


def make_image(
    encoding: str, width: int, height: int, data: bytes, step: Optional[int] = None, big_endian: int = 0
) -> Image:
    msg = Image()
    msg.encoding = encoding
    msg.width, msg.height = width, height
    msg.step = step if step is not None else (len(data) // height if height else 0)
    msg.is_bigendian = big_endian
    msg.data = array.array("B", data)  # what rclpy hands a subscriber
    return msg


def pad_rows(rows: np.ndarray, pad: int, rng: np.random.Generator) -> bytes:
    """Rows (H x row_bytes uint8) with ``pad`` garbage bytes appended to each row."""
    garbage = rng.integers(0, 256, (rows.shape[0], pad), dtype=np.uint8)
    return np.concatenate([rows, garbage], axis=1).tobytes()


# A 3 x 4 (h x w) BGR picture with distinct, known pixels.
BGR = np.arange(3 * 4 * 3, dtype=np.uint8).reshape(3, 4, 3) * 7


def encode(encoding: str, bgr: np.ndarray) -> bytes:
    """Row-major bytes of ``bgr`` in an 8-bit colour encoding (independent of the adapter's code)."""
    if encoding in ("bgr8", "8UC3"):
        px = bgr
    elif encoding == "rgb8":
        px = bgr[..., ::-1]
    elif encoding == "bgra8":
        px = np.concatenate([bgr, np.full(bgr.shape[:2] + (1,), 99, np.uint8)], axis=2)
    elif encoding == "rgba8":
        px = np.concatenate([bgr[..., ::-1], np.full(bgr.shape[:2] + (1,), 99, np.uint8)], axis=2)
    else:
        raise KeyError(encoding)
    return np.ascontiguousarray(px).tobytes()


@pytest.mark.parametrize("encoding", ["bgr8", "8UC3", "rgb8", "bgra8", "rgba8"])
def test_colour_encodings_known_pixels(encoding):
    h, w = BGR.shape[:2]
    out = image_to_bgr(make_image(encoding, w, h, encode(encoding, BGR)))
    assert out.dtype == np.uint8 and out.shape == (h, w, 3) and out.flags.c_contiguous
    np.testing.assert_array_equal(out, BGR)


def test_rgb8_pixel_by_pixel():
    # Spelled out once, so the test does not share a helper's mistake: pixel (row 1, col 2) is RGB
    # (10, 20, 30) in the message and must come out as BGR (30, 20, 10).
    rgb = np.zeros((3, 4, 3), np.uint8)
    rgb[1, 2] = (10, 20, 30)
    rgb[0, 0] = (255, 0, 0)
    out = image_to_bgr(make_image("rgb8", 4, 3, rgb.tobytes()))
    assert tuple(out[1, 2]) == (30, 20, 10)
    assert tuple(out[0, 0]) == (0, 0, 255)
    assert out[2].sum() == 0


@pytest.mark.parametrize("encoding", ["mono8", "8UC1", "MONO8"])
def test_mono8(encoding):
    grey = np.array([[0, 1, 2, 3], [100, 128, 200, 255]], np.uint8)
    out = image_to_bgr(make_image(encoding, 4, 2, grey.tobytes()))
    assert out.shape == (2, 4, 3)
    for c in range(3):
        np.testing.assert_array_equal(out[..., c], grey)


@pytest.mark.parametrize("encoding", ["mono16", "16UC1"])
def test_mono16_both_endiannesses_high_byte(encoding):
    values = np.array([[0, 255, 256, 65535], [0x1234, 0x8000, 0x00FF, 0xFF00]], np.uint16)
    expected = (values >> 8).astype(np.uint8)
    little = make_image(encoding, 4, 2, values.astype("<u2").tobytes(), big_endian=0)
    big = make_image(encoding, 4, 2, values.astype(">u2").tobytes(), big_endian=1)
    out_l, out_b = image_to_bgr(little), image_to_bgr(big)
    np.testing.assert_array_equal(out_l, out_b)
    np.testing.assert_array_equal(out_l[..., 1], expected)
    assert out_l.shape == (2, 4, 3)


def mosaic(bgr: np.ndarray, pattern: str) -> np.ndarray:
    """Bayer mosaic of a BGR image in ROS naming: ``pattern`` lists the first 2x2 block row-major."""
    channel = {"r": 2, "g": 1, "b": 0}
    out = np.zeros(bgr.shape[:2], np.uint8)
    for k, colour in enumerate(pattern):
        dy, dx = divmod(k, 2)
        out[dy::2, dx::2] = bgr[dy::2, dx::2, channel[colour]]
    return out


@pytest.mark.parametrize("pattern", ["rggb", "bggr", "gbrg", "grbg"])
def test_bayer_uniform_colour_demosaics_to_that_colour(pattern):
    colour = np.array([10, 100, 200], np.uint8)  # distinct B, G, R so any pattern mix-up shows
    bgr = np.broadcast_to(colour, (8, 10, 3)).copy()
    raw = mosaic(bgr, pattern)
    out = image_to_bgr(make_image(f"bayer_{pattern}8", 10, 8, raw.tobytes()))
    assert out.shape == (8, 10, 3)
    np.testing.assert_array_equal(out[2:6, 2:8], np.broadcast_to(colour, (4, 6, 3)))


@pytest.mark.parametrize("pattern", ["rggb", "bggr", "gbrg", "grbg"])
def test_bayer_smooth_image_close_to_original(pattern):
    # Beyond a uniform colour: a smooth colour ramp must survive demosaicing roughly intact.
    yy, xx = np.mgrid[0:16, 0:20]
    bgr = np.stack([xx * 10, 60 + yy * 5, 250 - xx * 10], axis=-1).astype(np.uint8)
    out = image_to_bgr(make_image(f"bayer_{pattern}8", 20, 16, mosaic(bgr, pattern).tobytes()))
    diff = np.abs(out[2:-2, 2:-2].astype(int) - bgr[2:-2, 2:-2].astype(int))
    assert diff.max() <= 12


def yuv_to_bgr_bt601(y, u, v):
    """BT.601 limited-range YUV -> BGR, the reference the 4:2:2 conversions are checked against."""
    c, d, e = y - 16.0, u - 128.0, v - 128.0
    r = 1.164 * c + 1.596 * e
    g = 1.164 * c - 0.392 * d - 0.813 * e
    b = 1.164 * c + 2.017 * d
    return np.clip(np.round([b, g, r]), 0, 255)


YUV_PAIRS = [  # (Y0, Y1, U, V) for two pixels sharing chroma
    (81, 81, 90, 240),  # red
    (145, 145, 54, 34),  # green
    (41, 41, 240, 110),  # blue
    (128, 200, 128, 128),  # two greys
]


@pytest.mark.parametrize("encoding", ["yuv422", "yuv422_yuy2"])
def test_yuv422_known_values(encoding):
    row = []
    for y0, y1, u, v in YUV_PAIRS:
        row += [u, y0, v, y1] if encoding == "yuv422" else [y0, u, y1, v]  # UYVY vs YUYV
    data = bytes(row * 2)  # two identical rows
    w = 2 * len(YUV_PAIRS)
    out = image_to_bgr(make_image(encoding, w, 2, data, step=2 * w))
    assert out.shape == (2, w, 3)
    for k, (y0, y1, u, v) in enumerate(YUV_PAIRS):
        for j, y in enumerate((y0, y1)):
            expected = yuv_to_bgr_bt601(y, u, v)
            assert np.abs(out[0, 2 * k + j].astype(float) - expected).max() <= 3, (encoding, k, j)
    np.testing.assert_array_equal(out[0], out[1])


CASES = {  # encoding -> bytes per pixel
    "bgr8": 3, "8UC3": 3, "rgb8": 3, "bgra8": 4, "rgba8": 4, "mono8": 1, "8UC1": 1, "mono16": 2,
    "16UC1": 2, "bayer_rggb8": 1, "bayer_bggr8": 1, "bayer_gbrg8": 1, "bayer_grbg8": 1,
    "yuv422": 2, "yuv422_yuy2": 2,
}


def test_every_supported_encoding_is_exercised():
    assert {e.lower() for e in CASES} == set(SUPPORTED_ENCODINGS)


@pytest.mark.parametrize("encoding", sorted(CASES))
@pytest.mark.parametrize("pad", [1, 3, 13])
def test_padded_step_ignores_garbage(encoding, pad):
    rng = np.random.default_rng(pad)
    h, w = 6, 8
    bpp = CASES[encoding]
    rows = rng.integers(0, 256, (h, w * bpp), dtype=np.uint8)
    tight = image_to_bgr(make_image(encoding, w, h, rows.tobytes(), step=w * bpp))
    padded = image_to_bgr(make_image(encoding, w, h, pad_rows(rows, pad, rng), step=w * bpp + pad))
    assert padded.shape == (h, w, 3) and padded.dtype == np.uint8 and padded.flags.c_contiguous
    np.testing.assert_array_equal(tight, padded)


def test_longer_data_is_accepted_tail_ignored():
    data = encode("bgr8", BGR) + b"\xff" * 17
    np.testing.assert_array_equal(image_to_bgr(make_image("bgr8", 4, 3, data, step=12)), BGR)


def test_bytes_data_accepted_and_copy_false_views():
    msg = make_image("bgr8", 4, 3, encode("bgr8", BGR))
    view = image_to_bgr(msg, copy=False)
    np.testing.assert_array_equal(view, BGR)
    assert np.shares_memory(view, np.frombuffer(msg.data, np.uint8))
    copied = image_to_bgr(msg)
    assert not np.shares_memory(copied, np.frombuffer(msg.data, np.uint8))


@pytest.mark.parametrize(
    "encoding, width, height, step, nbytes, match",
    [
        ("foo", 4, 3, 12, 36, "unsupported image encoding 'foo'"),
        ("32FC1", 4, 3, 16, 48, "32FC1"),
        ("16UC3", 4, 3, 24, 72, "16UC3"),
        ("8UC4", 4, 3, 16, 48, "8UC4"),
        ("rgb16", 4, 3, 24, 72, "rgb16"),
        ("", 4, 3, 12, 36, "unsupported"),
        ("bgr8", 4, 3, 12, 35, "35 bytes"),  # short data
        ("bgr8", 4, 3, 11, 36, "step is smaller"),  # step too small
        ("mono16", 4, 3, 7, 36, "step is smaller"),
        ("bgr8", 0, 3, 0, 0, "zero-sized"),
        ("bgr8", 4, 0, 12, 0, "zero-sized"),
        ("yuv422", 3, 2, 6, 12, "even width"),
    ],
)
def test_bad_raw_images_raise(encoding, width, height, step, nbytes, match):
    msg = make_image(encoding, width, height, bytes(nbytes), step=step)
    with pytest.raises(ImageConversionError, match=match):
        image_to_bgr(msg)


def test_error_is_a_value_error_with_one_line():
    with pytest.raises(ValueError) as info:
        image_to_bgr(make_image("bgr8", 4, 3, bytes(10), step=12))
    assert "\n" not in str(info.value) and "bgr8 image 4x3, step 12" in str(info.value)


def test_not_an_image_is_type_error():
    with pytest.raises(TypeError):
        image_to_bgr(Header())


def make_compressed(fmt: str, data: bytes) -> CompressedImage:
    msg = CompressedImage()
    msg.format = fmt
    msg.data = array.array("B", data)
    return msg


def smooth_bgr(h: int = 48, w: int = 64) -> np.ndarray:
    yy, xx = np.mgrid[0:h, 0:w]
    return np.stack([xx * 3, yy * 4, 255 - xx * 2], axis=-1).astype(np.uint8)


@pytest.mark.parametrize("fmt", ["png", "bgr8; png compressed bgr8", "PNG", ""])
def test_png_round_trip_exact(fmt):
    img = smooth_bgr()
    ok, buf = cv2.imencode(".png", img)
    assert ok
    np.testing.assert_array_equal(image_to_bgr(make_compressed(fmt, buf.tobytes())), img)


@pytest.mark.parametrize("fmt", ["jpeg", "bgr8; jpeg compressed bgr8", "rgb8; jpeg compressed bgr8", "jpg"])
def test_jpeg_round_trip_close(fmt):
    img = smooth_bgr()
    ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, 95])
    assert ok
    out = image_to_bgr(make_compressed(fmt, buf.tobytes()))
    assert out.shape == img.shape and out.dtype == np.uint8
    assert np.abs(out.astype(int) - img.astype(int)).mean() < 3


def test_compressed_mono_png_comes_out_bgr():
    grey = smooth_bgr()[..., 0].copy()
    ok, buf = cv2.imencode(".png", grey)
    out = image_to_bgr(make_compressed("mono8; png compressed mono8", buf.tobytes()))
    assert out.shape == grey.shape + (3,)
    np.testing.assert_array_equal(out[..., 2], grey)


@pytest.mark.parametrize(
    "fmt, data, match",
    [
        ("jpeg", b"definitely not a jpeg", "could not decode"),
        ("png", b"\x89PNG\r\n\x1a\n" + b"\x00" * 40, "could not decode"),
        ("jpeg", b"", "no data"),
        ("16UC1; compressedDepth png", b"\x00" * 20, "depth"),
        ("h264", b"\x00" * 20, "unsupported compressed format"),
    ],
)
def test_bad_compressed_raise(fmt, data, match):
    with pytest.raises(ImageConversionError, match=match):
        image_to_bgr(make_compressed(fmt, data))


def test_bgr_to_image_msg_round_trips():
    img = smooth_bgr(5, 7)
    header = Header(frame_id="cam_optical")
    header.stamp.sec, header.stamp.nanosec = 12, 345
    for encoding in ("bgr8", "rgb8"):
        msg = bgr_to_image_msg(img, header, encoding)
        assert (msg.width, msg.height, msg.step, msg.encoding, msg.is_bigendian) == (7, 5, 21, encoding, 0)
        assert msg.header.frame_id == "cam_optical" and msg.header.stamp.nanosec == 345
        assert msg.header is not header
        np.testing.assert_array_equal(image_to_bgr(msg), img)
    mono = bgr_to_image_msg(img, header, "mono8")
    assert mono.step == 7
    np.testing.assert_array_equal(image_to_bgr(mono)[..., 0], cv2.cvtColor(img, cv2.COLOR_BGR2GRAY))
    with pytest.raises(ImageConversionError):
        bgr_to_image_msg(img, header, "32FC1")
    with pytest.raises(ImageConversionError):
        bgr_to_image_msg(img.astype(np.float32), header)


def test_kitti_sized_bgr8_is_fast():
    img = np.random.default_rng(0).integers(0, 256, (375, 1242, 3), dtype=np.uint8)
    msg = bgr_to_image_msg(img)
    image_to_bgr(msg)  # warm up
    best_convert = min(_timed(lambda: image_to_bgr(msg)) for _ in range(20))
    best_copy = min(_timed(lambda: img.copy()) for _ in range(20))
    # "Well under 1 ms beyond the copy"; generous, the CPUs are shared.
    assert best_convert - best_copy < 1e-3, (best_convert, best_copy)


def _timed(fn) -> float:
    t = time.perf_counter()
    fn()
    return time.perf_counter() - t


BYTES_PER_PIXEL = {name.lower(): bpp for name, bpp in CASES.items()}
GOOD_ENCODINGS = sorted(CASES) + ["MONO8", "Bgr8"]
BAD_ENCODINGS = st.sampled_from(["32FC1", "16UC3", "8UC4", "rgb16", "", "jpeg"]) | st.text(max_size=12)


@st.composite
def fuzzed_images(draw):
    # Weighted by hand so that roughly half the examples are convertible: the fuzz should exercise
    # the success path (shapes, strides, endianness) as hard as the error paths.
    encoding = draw(st.sampled_from(GOOD_ENCODINGS)) if draw(st.integers(0, 9)) < 8 else draw(BAD_ENCODINGS)
    # Zero now and then (zero sizes have their own tests; hypothesis favours range ends, so a
    # plain integers(0, n) would spend most examples on them).
    width = 0 if draw(st.integers(0, 20)) == 7 else draw(st.integers(1, 24))
    height = 0 if draw(st.integers(0, 20)) == 7 else draw(st.integers(1, 24))
    bpp = BYTES_PER_PIXEL.get(encoding.lower(), draw(st.integers(1, 4)))
    if draw(st.booleans()):
        step = width * bpp + draw(st.integers(0, 5))  # plausible, maybe padded
    else:
        step = draw(st.integers(0, 120))  # anything, often too small
    # Mostly around step * height (where the interesting edge cases are), sometimes anything.
    exact = step * height
    length = draw(st.one_of(st.just(exact), st.integers(max(0, exact - 3), exact + 3), st.integers(0, 600)))
    data = draw(st.binary(min_size=length, max_size=length))
    msg = Image()
    msg.encoding = encoding
    msg.width, msg.height, msg.step = width, height, step
    msg.is_bigendian = draw(st.integers(0, 255))
    msg.data = array.array("B", data)
    return msg


@settings(max_examples=400, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(fuzzed_images())
def test_fuzzed_images_convert_or_raise_cleanly(msg):
    try:
        out = image_to_bgr(msg)
    except ImageConversionError:
        return
    assert isinstance(out, np.ndarray) and out.dtype == np.uint8
    assert out.shape == (msg.height, msg.width, 3)
    if msg.encoding.lower() in ("bgr8", "8uc3"):  # pixels too, read row by row through step
        raw = bytes(msg.data)
        rows = [raw[r * msg.step:r * msg.step + 3 * msg.width] for r in range(msg.height)]
        expected = np.frombuffer(b"".join(rows), np.uint8).reshape(msg.height, msg.width, 3)
        np.testing.assert_array_equal(out, expected)


@settings(max_examples=100, deadline=None)
@given(st.sampled_from(["jpeg", "png", "", "bgr8; jpeg compressed bgr8", "tiff"]), st.binary(max_size=300))
def test_fuzzed_compressed_convert_or_raise_cleanly(fmt, data):
    try:
        out = image_to_bgr(make_compressed(fmt, data))
    except ImageConversionError:
        return
    assert out.dtype == np.uint8 and out.ndim == 3 and out.shape[2] == 3
