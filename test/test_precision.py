"""Precision: one setting (auto/fp32/bf16/fp16), a capability check behind auto, bf16 close to fp32."""
from dataclasses import replace

import numpy as np
import pytest
import torch

from conftest import make_tiny_checkpoint
from rtm3d_core.deploy.checkpoint import load_checkpoint, read_checkpoint, save_checkpoint
from rtm3d_core.inference.detector import Detector
from rtm3d_core.core.precision import PrecisionError, cpu_has_native_bf16, resolve_precision


@pytest.fixture(scope="module")
def tiny_checkpoint(tmp_path_factory):
    return make_tiny_checkpoint(tmp_path_factory.mktemp("ckpt") / "tiny.pt", input_size=(320, 96), seed=3)


def test_auto_follows_the_cpu_capability():
    with_bf16 = resolve_precision("auto", "cpu", bf16_supported=lambda: True)
    assert (with_bf16.name, with_bf16.channels_last, with_bf16.dtype) == ("bf16", True, torch.bfloat16)
    without = resolve_precision("auto", "cpu", bf16_supported=lambda: False)
    assert (without.name, without.channels_last, without.dtype) == ("fp32", True, None)
    assert "auto" in without.describe() and without.describe().startswith("fp32 channels_last")
    # the real probe answers a bool, and auto agrees with it
    assert resolve_precision("auto", "cpu").name == ("bf16" if cpu_has_native_bf16() else "fp32")
    # explicit choices are honoured whatever the hardware (bf16 is then emulated, slowly)
    assert resolve_precision("bf16", "cpu", bf16_supported=lambda: False).name == "bf16"
    assert resolve_precision("FP32", "cpu").name == "fp32"


@pytest.mark.parametrize("amx, avx512_bf16", [(False, False), (True, False), (False, True)])
def test_native_bf16_means_amx_or_avx512_bf16_not_any_avx512(monkeypatch, amx, avx512_bf16):
    """oneDNN's own probe says yes on every AVX-512 CPU, where bf16 is converted, not computed (an Xeon with
    AVX-512F alone ran the shipped model 2.8x slower in bf16): only the two features count."""
    monkeypatch.setattr(torch.cpu, "_is_amx_tile_supported", lambda: amx)
    monkeypatch.setattr(torch.cpu, "_is_avx512_bf16_supported", lambda: avx512_bf16)
    expected = (amx or avx512_bf16) and torch.backends.mkldnn.is_available()
    assert cpu_has_native_bf16() == expected
    assert resolve_precision("auto", "cpu").name == ("bf16" if expected else "fp32")


def test_bad_precisions_are_typed_errors():
    with pytest.raises(PrecisionError, match="unknown precision 'half'"):
        resolve_precision("half", "cpu")
    with pytest.raises(PrecisionError, match="fp16 is for CUDA"):
        resolve_precision("fp16", "cpu")
    with pytest.raises(PrecisionError, match="bf16 is not supported"):
        resolve_precision("bf16", "cuda", bf16_supported=lambda: False)
    assert resolve_precision("auto", "cuda", bf16_supported=lambda: False).name == "fp16"


def test_bf16_outputs_are_fp32_and_close_to_fp32(tiny_checkpoint):
    model, _, _, _ = load_checkpoint(tiny_checkpoint)
    x = torch.randn(1, 3, 96, 320, generator=torch.Generator().manual_seed(0))
    fp32 = resolve_precision("fp32", "cpu")
    bf16 = resolve_precision("bf16", "cpu")
    with torch.inference_mode():
        ref = fp32.run(model, x)
        bf16.prepare_model(model)
        low = bf16.run(model, x)
    for name, value in low.items():
        # decoding only ever sees fp32, channels-first tensors
        assert value.dtype == torch.float32 and value.is_contiguous(), name
        scale = ref[name].abs().max().item() + 1e-6
        err = (value - ref[name]).abs().max().item() / scale
        # bf16 keeps 8 bits of mantissa (~0.4 %); errors compound over ~20 layers
        assert err < 0.05, (name, err)
    heat32 = torch.sigmoid(ref["main_center"])
    heat16 = torch.sigmoid(low["main_center"])
    assert (heat32 - heat16).abs().max() < 0.02


def test_detector_runs_in_its_precision(tiny_checkpoint, P2):
    """The Detector applies its precision (layout and autocast) and still returns fp64 boxes. (How close
    bf16 boxes are to fp32 ones is measured on the trained demo model: README, figures.)"""
    img = np.random.default_rng(1).integers(0, 255, (96, 320, 3), dtype=np.uint8)
    for name, channels_last in (("fp32", True), ("bf16", True)):
        det = Detector.from_checkpoint(tiny_checkpoint, precision=name)
        assert det.precision.name == name
        conv = next(p for p in det.model.parameters() if p.dim() == 4)
        assert conv.is_contiguous(memory_format=torch.channels_last) == channels_last or conv.shape[-1] == 1
        assert conv.dtype == torch.float32  # master weights stay fp32
        out, _ = det.detect(img, P2, decode=replace(det.config.decode, center_threshold=0.0))
        assert out and all(np.isfinite(d.location).all() and d.location.dtype == np.float64 for d in out)
    with pytest.raises(PrecisionError):
        Detector.from_checkpoint(tiny_checkpoint, precision="fp16")


def test_checkpoints_stay_fp32_and_contiguous_after_bf16_channels_last(tiny_checkpoint, tmp_path):
    model, config, stats, _ = load_checkpoint(tiny_checkpoint)
    resolve_precision("bf16", "cpu").prepare_model(model)
    assert any(p.dim() == 4 and not p.is_contiguous() for p in model.parameters())  # really NHWC now
    save_checkpoint(tmp_path / "again.pt", model, config, stats)
    state = read_checkpoint(tmp_path / "again.pt")["state_dict"]
    floats = [v for v in state.values() if v.is_floating_point()]
    assert floats and all(v.dtype == torch.float32 and v.is_contiguous() for v in floats)


def test_head_output_layers_run_in_fp32_under_autocast():
    """bf16 carries 8 significant bits: a bf16 log depth near 3.5 would come in steps of 1.6 % of the
    depth. The heads' output layer computes in fp32 from the bf16 hidden features instead."""
    from rtm3d_core.model.heads import Head

    torch.manual_seed(0)
    head = Head(16, 1, 8).eval()
    with torch.no_grad():
        head.out.bias.fill_(3.5)  # log depth of 33 m
        x = torch.randn(1, 16, 12, 20)
        with torch.autocast("cpu", dtype=torch.bfloat16):
            y = head(x)
            hidden = head.relu(head.conv(x))
        assert y.dtype == torch.float32
        exact = torch.nn.functional.conv2d(hidden.float(), head.out.weight, head.out.bias)
        assert torch.equal(y, exact)
        # a bf16 output could only take values on the 2^-6 grid near 3.5; these do not
        assert (torch.remainder(y, 2.0 ** -6) != 0).float().mean() > 0.9
