"""Plain-torch DCNv2 (rtm3d_core.model.dcn) and the authors' DLA-34 up-path (rtm3d_core.model.dla_up)."""
import io
import json
import math
from pathlib import Path

import pytest
import torch
import torch.nn.functional as F

from rtm3d_core.model.dcn import ModulatedDeformConv2d, modulated_deform_conv2d
from rtm3d_core.model.dla import DLA34
from rtm3d_core.model.dla_up import DLAUpNeck, bilinear_up_kernel

torch.set_num_threads(1)

KEYS_FILE = Path(__file__).parent / "data" / "km3d_dla34_neck_keys.json"


def _pair(v):
    return (v, v) if isinstance(v, int) else v


def _sample(img, y, x):
    """DCNv2's bilinear sampling of one channel (nested lists) with zeros outside the image."""
    h, w = len(img), len(img[0])
    if y <= -1 or y >= h or x <= -1 or x >= w:
        return 0.0
    y0, x0 = math.floor(y), math.floor(x)
    ly, lx = y - y0, x - x0

    def at(r, c):
        return img[r][c] if 0 <= r < h and 0 <= c < w else 0.0

    return ((1 - ly) * (1 - lx) * at(y0, x0) + (1 - ly) * lx * at(y0, x0 + 1)
            + ly * (1 - lx) * at(y0 + 1, x0) + ly * lx * at(y0 + 1, x0 + 1))


def reference_dcn(x, offset, mask, weight, bias, stride, padding, dilation):
    """Per output pixel, per tap: offset channel 2t is dy, 2t+1 is dx, tap t = i * kw + j."""
    (sh, sw), (ph, pw), (dh, dw) = _pair(stride), _pair(padding), _pair(dilation)
    b, c, h, w = x.shape
    o, _, kh, kw = weight.shape
    ho = (h + 2 * ph - dh * (kh - 1) - 1) // sh + 1
    wo = (w + 2 * pw - dw * (kw - 1) - 1) // sw + 1
    xl, ol, ml, wl = x.tolist(), offset.tolist(), mask.tolist(), weight.tolist()
    out = [[[[bias[q].item() for _ in range(wo)] for _ in range(ho)] for q in range(o)] for _ in range(b)]
    for n in range(b):
        for r in range(ho):
            for s in range(wo):
                for i in range(kh):
                    for j in range(kw):
                        t = i * kw + j
                        y = r * sh - ph + i * dh + ol[n][2 * t][r][s]
                        xx = s * sw - pw + j * dw + ol[n][2 * t + 1][r][s]
                        for ch in range(c):
                            v = _sample(xl[n][ch], y, xx) * ml[n][t][r][s]
                            for q in range(o):
                                out[n][q][r][s] += wl[q][ch][i][j] * v
    return torch.tensor(out, dtype=x.dtype)


def _random_case(h, w, kernel, stride, padding, dilation, seed=0, dtype=torch.float64):
    g = torch.Generator().manual_seed(seed)
    kh, kw = _pair(kernel)
    (sh, sw), (ph, pw), (dh, dw) = _pair(stride), _pair(padding), _pair(dilation)
    ho = (h + 2 * ph - dh * (kh - 1) - 1) // sh + 1
    wo = (w + 2 * pw - dw * (kw - 1) - 1) // sw + 1
    x = torch.randn(2, 3, h, w, generator=g, dtype=dtype)
    weight = torch.randn(4, 3, kh, kw, generator=g, dtype=dtype)
    bias = torch.randn(4, generator=g, dtype=dtype)
    # A few pixels of displacement: many taps land outside the image or straddle its border.
    offset = (torch.rand(2, 2 * kh * kw, ho, wo, generator=g, dtype=dtype) - 0.5) * 6
    # Exact border cases at output (0, 0), tap 0 (regular position (-ph, -pw)): y on -1 (gives 0),
    # y on 0 (a pixel row), y halfway outside; same for x with the last tap at the far side.
    offset[0, 0, 0, 0], offset[0, 1, 0, 0] = -1.0 + ph, 0.25 + pw
    offset[1, 0, 0, 0], offset[1, 1, 0, 0] = 0.0 + ph, -0.5 + pw
    if ho > 1:
        offset[0, 0, 1, 0] = -0.5 + ph - sh
    last = kh * kw - 1
    offset[0, 2 * last + 1, 0, wo - 1] = w - ((wo - 1) * sw - pw + (kw - 1) * dw)  # x exactly W: 0
    offset[1, 2 * last + 1, 0, wo - 1] = w - 0.5 - ((wo - 1) * sw - pw + (kw - 1) * dw)
    mask = torch.rand(2, kh * kw, ho, wo, generator=g, dtype=dtype)
    return x, offset, mask, weight, bias


CASES = [  # (H, W, kernel, stride, padding, dilation)
    (5, 7, 3, 1, 1, 1),
    (5, 7, 3, 2, 1, 1),
    (5, 7, 3, 1, 2, 2),
    (6, 7, (2, 3), (1, 2), (0, 1), 1),  # non-square: catches a swapped tap order or dy/dx
    (1, 6, 3, 1, 1, 1),  # a one-pixel-high image: normalisation must not divide by H - 1
    (1, 1, 3, 1, 1, 1),
]


@pytest.mark.parametrize("loop_taps", [False, True])
@pytest.mark.parametrize("h,w,kernel,stride,padding,dilation", CASES)
def test_matches_per_pixel_reference(h, w, kernel, stride, padding, dilation, loop_taps):
    x, offset, mask, weight, bias = _random_case(h, w, kernel, stride, padding, dilation)
    expected = reference_dcn(x, offset, mask, weight, bias, stride, padding, dilation)
    got = modulated_deform_conv2d(x, offset, mask, weight, bias, stride, padding, dilation, loop_taps=loop_taps)
    assert got.shape == expected.shape
    assert (got - expected).abs().max().item() <= 1e-5
    got32 = modulated_deform_conv2d(x.float(), offset.float(), mask.float(), weight.float(), bias.float(),
                                    stride, padding, dilation, loop_taps=loop_taps)
    assert (got32.double() - expected).abs().max().item() <= 1e-4


@pytest.mark.parametrize("stride,padding,dilation", [(1, 1, 1), (2, 1, 1), (1, 2, 2), (2, 0, 1)])
def test_zero_offsets_unit_mask_is_conv2d(stride, padding, dilation):
    x, offset, mask, weight, bias = _random_case(9, 11, 3, stride, padding, dilation, seed=3)
    got = modulated_deform_conv2d(x, torch.zeros_like(offset), torch.ones_like(mask), weight, bias,
                                  stride, padding, dilation)
    torch.testing.assert_close(got, F.conv2d(x, weight, bias, stride, padding, dilation))


def test_fresh_layer_is_half_conv_plus_bias():
    # init_offset zeroes conv_offset_mask: offsets 0, mask sigmoid(0) = 0.5 scales the samples
    # but not the bias, so the layer is 0.5 * conv(x) + bias.
    torch.manual_seed(0)
    layer = ModulatedDeformConv2d(3, 4, 3, stride=1, padding=1).double()
    with torch.no_grad():
        layer.bias.normal_()
    x = torch.randn(2, 3, 8, 10, dtype=torch.float64)
    expected = 0.5 * F.conv2d(x, layer.weight, None, 1, 1) + layer.bias.view(1, -1, 1, 1)
    torch.testing.assert_close(layer(x), expected)
    assert not torch.allclose(layer(x), F.conv2d(x, layer.weight, layer.bias, 1, 1))


def test_offset_layout_dy_then_dx():
    # dx = +1 on every tap (the second channel of each pair) moves the whole 3x3 window one pixel
    # right: a conv with the zero padding taken from the left and added on the right.
    torch.manual_seed(1)
    x = torch.randn(1, 2, 6, 8, dtype=torch.float64)
    weight = torch.randn(3, 2, 3, 3, dtype=torch.float64)
    offset = torch.zeros(1, 18, 6, 8, dtype=torch.float64)
    offset[:, 1::2] = 1.0
    got = modulated_deform_conv2d(x, offset, torch.ones(1, 9, 6, 8, dtype=torch.float64), weight, None, 1, 1, 1)
    torch.testing.assert_close(got, F.conv2d(F.pad(x, (0, 2, 1, 1)), weight))
    offset[:, 1::2], offset[:, 0::2] = 0.0, 1.0  # dy = +1: one row down
    got = modulated_deform_conv2d(x, offset, torch.ones(1, 9, 6, 8, dtype=torch.float64), weight, None, 1, 1, 1)
    torch.testing.assert_close(got, F.conv2d(F.pad(x, (1, 1, 0, 2)), weight))


def test_module_splits_predictor_like_the_authors():
    torch.manual_seed(2)
    layer = ModulatedDeformConv2d(3, 5, 3, stride=2, padding=1).double()
    with torch.no_grad():
        layer.conv_offset_mask.weight.normal_(std=0.3)
        layer.conv_offset_mask.bias.normal_()
    x = torch.randn(2, 3, 9, 7, dtype=torch.float64)
    # The authors' DCN.forward: chunk(3), cat the first two, sigmoid the third.
    o1, o2, m = torch.chunk(layer.conv_offset_mask(x), 3, dim=1)
    offset, mask = torch.cat((o1, o2), 1), torch.sigmoid(m)
    expected = reference_dcn(x, offset, mask, layer.weight, layer.bias, 2, 1, 1)
    torch.testing.assert_close(layer(x), expected)
    assert set(layer.state_dict()) == {"weight", "bias", "conv_offset_mask.weight", "conv_offset_mask.bias"}
    assert tuple(layer.conv_offset_mask.weight.shape) == (27, 3, 3, 3)


def test_rejects_unsupported_configuration():
    with pytest.raises(NotImplementedError, match="deformable_groups"):
        ModulatedDeformConv2d(4, 4, 3, padding=1, deformable_groups=2)
    x = torch.randn(1, 3, 5, 5)
    with pytest.raises(ValueError, match="offset"):
        modulated_deform_conv2d(x, torch.zeros(1, 18, 4, 4), torch.ones(1, 9, 5, 5), torch.randn(2, 3, 3, 3),
                                None, 1, 1, 1)


def test_gradients_flow():
    torch.manual_seed(3)
    layer = ModulatedDeformConv2d(3, 4, 3, padding=1)
    with torch.no_grad():
        layer.conv_offset_mask.weight.normal_(std=0.2)
    x = torch.randn(2, 3, 7, 9, requires_grad=True)
    layer(x).square().mean().backward()
    for name, grad in [("input", x.grad), ("weight", layer.weight.grad), ("bias", layer.bias.grad),
                       ("offset_mask.weight", layer.conv_offset_mask.weight.grad),
                       ("offset_mask.bias", layer.conv_offset_mask.bias.grad)]:
        assert grad is not None and torch.isfinite(grad).all(), name
        assert grad.abs().sum() > 0, name


def test_bf16_autocast():
    torch.manual_seed(4)
    layer = ModulatedDeformConv2d(8, 8, 3, padding=1)
    with torch.no_grad():
        layer.conv_offset_mask.weight.normal_(std=0.1)
    x = torch.randn(1, 8, 24, 80)
    ref = layer(x)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        out = layer(x)
    assert out.dtype == torch.bfloat16
    assert torch.isfinite(out).all()
    assert (out.float() - ref).abs().max() <= 0.05 * ref.abs().max()


@pytest.mark.filterwarnings("ignore::DeprecationWarning")  # the legacy exporter's notice
def test_onnx_export_matches_torch():
    pytest.importorskip("onnx")
    ort = pytest.importorskip("onnxruntime")
    torch.manual_seed(5)
    layer = ModulatedDeformConv2d(3, 4, 3, padding=1).eval()
    with torch.no_grad():
        layer.conv_offset_mask.weight.normal_(std=0.3)
        layer.bias.normal_()
    x = torch.randn(1, 3, 8, 10)
    buffer = io.BytesIO()
    torch.onnx.export(layer, (x,), buffer, input_names=["x"], output_names=["y"], opset_version=17, dynamo=False)
    session = ort.InferenceSession(buffer.getvalue(), providers=["CPUExecutionProvider"])
    (got,) = session.run(None, {"x": x.numpy()})
    with torch.no_grad():
        expected = layer(x)
    assert (torch.from_numpy(got) - expected).abs().max().item() <= 1e-4


def test_neck_state_dict_matches_authors_keys():
    # test/data/km3d_dla34_neck_keys.json: (key, shape) of the authors' DLASeg dla_up.* and
    # ida_up.* (down_ratio 4, last_level 5), dumped from their pose_dla_dcn.py, in their order.
    expected = [(k, tuple(s)) for k, s in json.loads(KEYS_FILE.read_text())]
    neck = DLAUpNeck()
    assert [(k, tuple(v.shape)) for k, v in neck.state_dict().items()] == expected
    assert [name for name, _ in neck.named_children()] == ["dla_up", "ida_up"]
    neck.load_state_dict({k: torch.zeros(s) for k, s in expected}, strict=True)


def test_neck_output_and_init():
    torch.manual_seed(6)
    backbone, neck = DLA34().eval(), DLAUpNeck().eval()
    assert neck.channels == (64,)
    with torch.no_grad():
        features = backbone(torch.randn(1, 3, 96, 320))
        kept = [f.clone() for f in features]
        before = list(features)
        out = neck(features)
    assert isinstance(out, list) and len(out) == 1
    assert tuple(out[0].shape) == (1, 64, 24, 80)
    assert torch.isfinite(out[0]).all()
    assert all(a is b for a, b in zip(features, before)) and len(features) == 4
    assert all(torch.equal(a, b) for a, b in zip(features, kept))

    # The authors' fill_up_weights: every depthwise channel is the separable bilinear kernel.
    ramp4 = torch.tensor([0.25, 0.75, 0.75, 0.25])
    ramp8 = torch.tensor([0.125, 0.375, 0.625, 0.875, 0.875, 0.625, 0.375, 0.125])
    torch.testing.assert_close(bilinear_up_kernel(4), torch.outer(ramp4, ramp4))
    torch.testing.assert_close(bilinear_up_kernel(8), torch.outer(ramp8, ramp8))
    assert torch.equal(neck.ida_up.up_2.weight, torch.outer(ramp8, ramp8).expand(64, 1, 8, 8))
    assert torch.equal(neck.dla_up.ida_0.up_1.weight, torch.outer(ramp4, ramp4).expand(256, 1, 4, 4))
    bn = neck.dla_up.ida_1.node_2.actf[0]
    assert torch.equal(bn.weight, torch.ones(128)) and torch.equal(bn.bias, torch.zeros(128))
    assert torch.count_nonzero(neck.ida_up.node_1.conv.conv_offset_mask.weight) == 0
