"""Modulated deformable convolution (DCNv2, Zhu et al., "Deformable ConvNets v2") in plain torch.

The authors' DLA-34 up-path (``pose_dla_dcn.py``) uses DCNv2 from a compiled CUDA extension that
has no CPU kernel and does not build against current torch. This module replaces it: the
sampling is ``F.grid_sample`` and the reduction one matmul, so it runs on any device, has
autograd for free and exports to ONNX (GridSample, opset >= 16) without a custom op.

For an output position (ho, wo) and kernel tap t = i * kw + j the sampling position in input
pixel coordinates is::

    y = ho * stride_h - pad_h + i * dilation_h + offset[:, 2 * t]
    x = wo * stride_w - pad_w + j * dilation_w + offset[:, 2 * t + 1]

i.e. ``offset`` [B, 2*kh*kw, Ho, Wo] interleaves (dy, dx) per tap, dy first, taps in row-major
order; ``mask`` [B, kh*kw, Ho, Wo] multiplies each tap's sample. Sampling is bilinear with zeros
outside the image: a position with y <= -1, y >= H, x <= -1 or x >= W gives 0, and a position
partly outside interpolates with 0 for its missing corners (that is also what grid_sample with
``padding_mode='zeros'`` does, so no extra masking is needed). The result is
``sum_{c, t} weight[o, c, i, j] * mask_t * sample_t(c) + bias[o]``.

``ModulatedDeformConv2d`` carries the authors' ``DCN`` parameter names (``weight``, ``bias``,
``conv_offset_mask.{weight,bias}``) so their checkpoints load key for key, and predicts offsets
and masks the same way: one conv gives 3*kh*kw channels, the first 2*kh*kw are the offsets in the
layout above, the last kh*kw pass through a sigmoid to become the mask.
"""
from __future__ import annotations

import math
from typing import Optional, Tuple, Union

import torch
import torch.nn.functional as F
from torch import nn

IntPair = Union[int, Tuple[int, int]]


def _pair(v: IntPair) -> Tuple[int, int]:
    if isinstance(v, int):
        return v, v
    a, b = v
    return int(a), int(b)


def _output_size(size: int, kernel: int, stride: int, padding: int, dilation: int) -> int:
    return (size + 2 * padding - (dilation * (kernel - 1) + 1)) // stride + 1


def _tap_offsets(kh: int, kw: int, dh: int, dw: int, dtype: torch.dtype,
                 device: torch.device) -> Tuple[torch.Tensor, torch.Tensor]:
    """Regular-grid displacement of every tap, row-major: ([kh*kw], [kh*kw])."""
    # arange/expand rather than torch.tensor(list): a trace then records ops, not a warned-about constant
    ty = (torch.arange(kh, dtype=dtype, device=device) * dh).view(kh, 1).expand(kh, kw).reshape(kh * kw)
    tx = (torch.arange(kw, dtype=dtype, device=device) * dw).view(1, kw).expand(kh, kw).reshape(kh * kw)
    return ty, tx


def modulated_deform_conv2d(
    input: torch.Tensor,
    offset: torch.Tensor,
    mask: torch.Tensor,
    weight: torch.Tensor,
    bias: Optional[torch.Tensor] = None,
    stride: IntPair = 1,
    padding: IntPair = 0,
    dilation: IntPair = 1,
    *,
    loop_taps: bool = False,
) -> torch.Tensor:
    """DCNv2 forward: input [B, C, H, W], offset [B, 2*kh*kw, Ho, Wo] ((dy, dx) per tap),
    mask [B, kh*kw, Ho, Wo], weight [O, C, kh, kw], bias [O] or None -> [B, O, Ho, Wo].

    ``loop_taps`` samples and reduces one tap at a time instead of building the whole
    [B, C*kh*kw, Ho*Wo] column matrix: the same result with a 1/(kh*kw) sized buffer, at the cost
    of kh*kw smaller matmuls.
    """
    sh, sw = _pair(stride)
    ph, pw = _pair(padding)
    dh, dw = _pair(dilation)
    # Every size is read here once: under tracing each read is an op of the exported graph.
    b, c, h, w = input.shape
    out_channels, weight_in, kh, kw = weight.shape
    ho = _output_size(h, kh, sh, ph, dh)
    wo = _output_size(w, kw, sw, pw, dw)
    taps = kh * kw
    # Under tracing the sizes are traced values and the checks would become warned-about
    # constants; the eager run that precedes an export has made them already.
    if not torch.jit.is_tracing():
        _check_shapes(c, weight_in, offset, mask, (b, taps, ho, wo))

    # Positions need full precision: in bf16 a coordinate near 300 has a step of 2 pixels. So
    # coordinates and sampling run in fp32 (fp64 stays fp64) and only the matmul sees input's dtype.
    sdtype = input.dtype if input.dtype in (torch.float32, torch.float64) else torch.float32
    src = _sampling_source(input, sdtype)
    grid = _sampling_grid(offset, (b, taps, ho, wo), (h, w), (kh, kw), (sh, sw), (ph, pw), (dh, dw), sdtype,
                          input.device)
    m = mask.to(sdtype)
    length = ho * wo
    if not loop_taps:
        out = _modulated_matmul(src, grid, m, weight, (b, c, taps, ho, wo, length), out_channels, input.dtype)
    else:
        out = _modulated_matmul_per_tap(src, grid, m, weight, (b, c, taps, length), kw, input.dtype)
    out = out.view(b, out_channels, ho, wo)
    if bias is not None:
        # In the matmul's dtype, as conv2d's bias: fp32 bias would lift a bf16 autocast result.
        out = out + bias.to(out.dtype).view(1, out_channels, 1, 1)
    return out


def _check_shapes(channels: int, weight_in: int, offset: torch.Tensor, mask: torch.Tensor,
                  grid: Tuple[int, int, int, int]) -> None:
    """Refuse weight, offset and mask that do not fit the input; ``grid`` is (B, taps, Ho, Wo)."""
    b, taps, ho, wo = grid
    if weight_in != channels:
        raise ValueError(f"weight expects {weight_in} input channels, input has {channels} (groups are not supported)")
    if tuple(offset.shape) != (b, 2 * taps, ho, wo):
        raise ValueError(f"offset must be {(b, 2 * taps, ho, wo)}, got {tuple(offset.shape)}")
    if tuple(mask.shape) != (b, taps, ho, wo):
        raise ValueError(f"mask must be {(b, taps, ho, wo)}, got {tuple(mask.shape)}")


def _sampling_source(input: torch.Tensor, sdtype: torch.dtype) -> torch.Tensor:
    """``input`` in the sampling dtype, in the memory layout grid_sample reads fastest."""
    src = input.to(sdtype)
    if src.device.type == "cpu":
        # torch's CPU grid_sample measured ~2x faster on channels-last input (C=64, 96x320);
        # its output is contiguous NCHW either way, so nothing below changes.
        src = src.contiguous(memory_format=torch.channels_last)
    return src


def _sampling_grid(offset: torch.Tensor, grid: Tuple[int, int, int, int], in_size: Tuple[int, int],
                   kernel: Tuple[int, int], stride: Tuple[int, int], padding: Tuple[int, int],
                   dilation: Tuple[int, int], sdtype: torch.dtype, device: torch.device) -> torch.Tensor:
    """grid_sample's grid [B, T, Ho, Wo, 2] (``grid`` = (B, T, Ho, Wo), T = kh*kw taps) of every tap's
    sampling position (the module docstring's y and x), normalised to [-1, 1] as (x, y)."""
    b, taps, ho, wo = grid
    h, w = in_size
    (kh, kw), (sh, sw), (ph, pw), (dh, dw) = kernel, stride, padding, dilation
    ty, tx = _tap_offsets(kh, kw, dh, dw, sdtype, device)
    oy = torch.arange(ho, dtype=sdtype, device=device) * sh - ph
    ox = torch.arange(wo, dtype=sdtype, device=device) * sw - pw
    off = offset.to(sdtype).view(b, taps, 2, ho, wo)
    py = off[:, :, 0] + (ty.view(taps, 1, 1) + oy.view(1, ho, 1))
    px = off[:, :, 1] + (tx.view(taps, 1, 1) + ox.view(1, 1, wo))
    # align_corners=False: pixel index p is (2p + 1) / size - 1, which grid_sample maps back to p,
    # for every size including 1 (align_corners=True would divide by size - 1). With padding 'zeros' the
    # border rule is DCNv2's: out-of-image corners contribute 0, whichever normalisation is used.
    return torch.stack(((2.0 * px + 1.0) / w - 1.0, (2.0 * py + 1.0) / h - 1.0), dim=-1)


def _modulated_matmul(src: torch.Tensor, grid: torch.Tensor, m: torch.Tensor, weight: torch.Tensor,
                      sizes: Tuple[int, int, int, int, int, int], out_channels: int,
                      dtype: torch.dtype) -> torch.Tensor:
    """[B, O, Ho*Wo]: all taps sampled in one grid_sample, weighted by the mask, reduced in one matmul
    (``sizes`` is (B, C, taps, Ho, Wo, Ho*Wo))."""
    b, c, taps, ho, wo, length = sizes
    sampled = F.grid_sample(src, grid.view(b, taps * ho, wo, 2), mode="bilinear",
                            padding_mode="zeros", align_corners=False)  # [B, C, T*Ho, Wo]
    sampled = sampled.reshape(b, c, taps, length)
    if torch.is_grad_enabled() and (sampled.requires_grad or m.requires_grad):
        cols = sampled * m.view(b, 1, taps, length)
    else:  # inference: the largest buffer here, no need for a second one
        cols = sampled.mul_(m.view(b, 1, taps, length))
    # [C, T] flattening is weight.view(O, C*kh*kw)'s order: channel-major, then row-major taps
    return torch.matmul(weight.reshape(out_channels, c * taps), cols.reshape(b, c * taps, length).to(dtype))


def _modulated_matmul_per_tap(src: torch.Tensor, grid: torch.Tensor, m: torch.Tensor, weight: torch.Tensor,
                              sizes: Tuple[int, int, int, int], kw: int, dtype: torch.dtype) -> torch.Tensor:
    """[B, O, Ho*Wo] as _modulated_matmul, one tap at a time (``sizes`` is (B, C, taps, Ho*Wo)): a
    buffer of one tap's samples instead of all of them."""
    b, c, taps, length = sizes
    out = None
    for t in range(taps):
        sampled = F.grid_sample(src, grid[:, t], mode="bilinear", padding_mode="zeros",
                                align_corners=False)  # [B, C, Ho, Wo]
        col = (sampled * m[:, t:t + 1]).reshape(b, c, length).to(dtype)
        part = torch.matmul(weight[:, :, t // kw, t % kw], col)
        out = part if out is None else out + part
    return out


class ModulatedDeformConv2d(nn.Module):
    """DCNv2 layer with its own offset/mask predictor; a drop-in for the authors' ``DCN``.

    ``conv_offset_mask`` (same kernel, stride, padding) predicts 3*kh*kw channels: offsets
    (first 2*kh*kw, (dy, dx) per tap) and mask logits (last kh*kw). It starts at zero, as the
    authors' ``init_offset`` does, so a fresh layer samples the regular grid with mask
    sigmoid(0) = 0.5: it computes 0.5 * conv2d(x, weight) + bias.
    """

    def __init__(
        self,
        in_channels: int,
        out_channels: int,
        kernel_size: IntPair,
        stride: IntPair = 1,
        padding: IntPair = 0,
        dilation: IntPair = 1,
        deformable_groups: int = 1,
        loop_taps: bool = False,
    ) -> None:
        super().__init__()
        if deformable_groups != 1:
            raise NotImplementedError(
                f"ModulatedDeformConv2d supports deformable_groups=1 only, got {deformable_groups}")
        self.in_channels = in_channels
        self.out_channels = out_channels
        self.kernel_size = _pair(kernel_size)
        self.stride = _pair(stride)
        self.padding = _pair(padding)
        self.dilation = _pair(dilation)
        self.deformable_groups = deformable_groups
        self.loop_taps = loop_taps
        kh, kw = self.kernel_size
        self.weight = nn.Parameter(torch.empty(out_channels, in_channels, kh, kw))
        self.bias = nn.Parameter(torch.empty(out_channels))
        # The authors' predictor omits dilation, which only agrees in size with the main conv at
        # dilation 1 (their only use); passing it keeps the two output grids equal for any dilation.
        self.conv_offset_mask = nn.Conv2d(in_channels, 3 * kh * kw, self.kernel_size, stride=self.stride,
                                          padding=self.padding, dilation=self.dilation, bias=True)
        self.reset_parameters()

    def reset_parameters(self) -> None:
        # The authors' DCNv2 init: uniform(+-1/sqrt(fan_in)) weight, zero bias, zero predictor.
        fan_in = self.in_channels * self.kernel_size[0] * self.kernel_size[1]
        bound = 1.0 / math.sqrt(fan_in)
        nn.init.uniform_(self.weight, -bound, bound)
        nn.init.zeros_(self.bias)
        nn.init.zeros_(self.conv_offset_mask.weight)
        nn.init.zeros_(self.conv_offset_mask.bias)

    def offset_and_mask(self, x: torch.Tensor) -> Tuple[torch.Tensor, torch.Tensor]:
        """Predicted offset [B, 2*kh*kw, Ho, Wo] and mask (after the sigmoid) [B, kh*kw, Ho, Wo]."""
        out = self.conv_offset_mask(x)
        taps = self.kernel_size[0] * self.kernel_size[1]
        # The authors' chunk(3) then cat(o1, o2) is exactly the first 2*taps channels: o1 is not
        # "all dy", the (dy, dx) interleave runs through both chunks.
        return out[:, : 2 * taps], torch.sigmoid(out[:, 2 * taps:])

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        offset, mask = self.offset_and_mask(x)
        return modulated_deform_conv2d(x, offset, mask, self.weight, self.bias, self.stride, self.padding,
                                       self.dilation, loop_taps=self.loop_taps)

    def extra_repr(self) -> str:
        return (f"{self.in_channels}, {self.out_channels}, kernel_size={self.kernel_size}, stride={self.stride}, "
                f"padding={self.padding}, dilation={self.dilation}, loop_taps={self.loop_taps}")
