"""ONNX export and the onnxruntime backend: parity with torch fp32, self-describing metadata,
one-line errors."""
import subprocess
import sys
from dataclasses import replace

import numpy as np
import pytest
import torch

from rtm3d_core.inference.backends import BackendError, OnnxRunner, TorchRunner, choose_providers, resolve_backend
from rtm3d_core.deploy.checkpoint import load_checkpoint, read_checkpoint, write_payload
from rtm3d_core.inference.detector import Detector
from rtm3d_core.core.precision import resolve_precision
from rtm3d_core.cli.export import main as export_main
from rtm3d_core.deploy.export import ExportError, export_checkpoint, read_metadata
from rtm3d_core.core.precision import PrecisionError
from conftest import make_tiny_checkpoint

W, H = 320, 96
# fp32 ONNX Runtime vs fp32 torch: the same math in another summation order. Measured max abs
# difference ~1e-6 on logits of magnitude ~2; 1e-4 absolute + 1e-4 relative leaves room for other CPUs.
ATOL, RTOL = 1e-4, 1e-4


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    """A tiny checkpoint with a record a newer release might add (a training camera) besides the weights."""
    path = make_tiny_checkpoint(tmp_path_factory.mktemp("ckpt") / "tiny.pt", (W, H))
    data = read_checkpoint(path)
    data["training_camera"] = {"P2": torch.eye(3, 4, dtype=torch.float64), "height_m": 1.65, "source": "synth"}
    data["extra"] = {"epoch": 3, "optimizer": {"state": {0: {"exp_avg": torch.ones(5)}}}, "best_ap": float("nan")}
    write_payload(str(path), data)
    return path


@pytest.fixture(scope="module")
def onnx_file(tiny, tmp_path_factory):
    out = tmp_path_factory.mktemp("onnx") / "tiny.onnx"
    assert export_main([str(tiny), str(out)]) == 0
    return out


def _images(n=1, w=W, h=H, seed=0):
    return torch.from_numpy(np.random.default_rng(seed).standard_normal((n, 3, h, w)).astype(np.float32))


def _assert_close(ref, got):
    assert set(got) == set(ref)
    for name in ref:
        assert got[name].dtype == torch.float32 and got[name].shape == ref[name].shape, name
        torch.testing.assert_close(got[name], ref[name], atol=ATOL, rtol=RTOL, msg=name)


def test_onnxruntime_outputs_match_torch_fp32(tiny, onnx_file):
    model, *_ = load_checkpoint(tiny)
    torch_runner = TorchRunner(model, torch.device("cpu"), "fp32")
    ort_runner = OnnxRunner(onnx_file)
    x = _images()
    with torch.inference_mode():
        ref = torch_runner(x)
    got = ort_runner(x)
    # named after the heads, in the model's head order
    assert ort_runner.output_names == list(model.head_names)
    assert ort_runner.input_size == (W, H)
    _assert_close(ref, got)


def test_dynamic_export_runs_other_sizes_and_batches(tiny, tmp_path):
    out = tmp_path / "dyn.onnx"
    assert export_main([str(tiny), str(out), "--dynamic", "--opset", "13"]) == 0
    runner = OnnxRunner(out)
    assert runner.input_size is None and read_metadata(out).dynamic
    model, *_ = load_checkpoint(tiny)
    x = _images(n=2, w=160, h=64, seed=1)
    with torch.inference_mode():
        ref = TorchRunner(model, torch.device("cpu"), "fp32")(x)
    got = runner(x)
    assert got["main_center"].shape == (2, 3, 16, 40)
    _assert_close(ref, got)


def test_metadata_round_trips_config_stats_and_records(tiny, onnx_file):
    _, config, dim_stats, _ = load_checkpoint(tiny)
    info = read_metadata(onnx_file)
    assert info.config == config  # every section, the solver's calibration included
    assert info.dim_stats.class_names == dim_stats.class_names
    np.testing.assert_array_equal(info.dim_stats.mean, dim_stats.mean)
    np.testing.assert_array_equal(info.dim_stats.std, dim_stats.std)
    assert info.class_names == tuple(config.model.class_names)
    # whatever else the checkpoint holds comes along as JSON, training state excepted
    camera = info.checkpoint["training_camera"]
    assert camera["P2"] == np.eye(3, 4).tolist() and camera["height_m"] == 1.65
    assert info.checkpoint["extra"] == {"epoch": 3, "best_ap": "nan"}
    assert not info.dynamic


def test_export_input_size_is_the_graphs_and_the_detectors(tiny, tmp_path):
    out = tmp_path / "small.onnx"
    assert export_main([str(tiny), str(out), "--input-size", "160", "64"]) == 0
    assert read_metadata(out).config.model.input_size == (160, 64)
    det = Detector.from_file(out)
    assert det.input_size == (160, 64) and OnnxRunner(out).input_size == (160, 64)
    assert export_main([str(tiny), str(tmp_path / "bad.onnx"), "--input-size", "100", "64"]) == 1


def test_detector_on_onnxruntime_finds_the_same_boxes(tiny, onnx_file, P2):
    # Normalisation off: a fixed-shape export crops/pads a normalised image to its own size, torch
    # does not (test below), and this test is about the backends, not the input.
    ref = Detector.from_checkpoint(tiny, precision="fp32", camera_normalization="off")
    det = Detector.from_file(onnx_file, camera_normalization="off")
    assert det.backend == "onnxruntime" and ref.backend == "torch"
    assert det.backend_description.startswith("onnxruntime fp32 (CPUExecutionProvider")
    assert det.model is None and det.precision.name == "fp32"
    image = np.random.default_rng(2).integers(0, 255, (375, 1242, 3), dtype=np.uint8)
    decode = replace(ref.config.decode, center_threshold=0.0, vertex_threshold=0.0)
    a, _ = ref.detect(image, P2, decode=decode)
    b, timing = det.detect(image, P2, decode=decode)
    assert set(timing) == {"preprocess", "network", "decode", "far_field", "exposure_gain"} and len(a) == len(b) > 0
    assert [d.class_name for d in a] == [d.class_name for d in b]
    np.testing.assert_allclose([d.score for d in b], [d.score for d in a], atol=1e-4)
    np.testing.assert_allclose(np.array([d.location for d in b]), np.array([d.location for d in a]), atol=1e-2)


def test_onnxruntime_backend_takes_a_checkpoint(tiny):
    det = Detector.from_file(tiny, backend="onnxruntime")  # exported in memory
    assert det.backend == "onnxruntime" and det.input_size == (W, H)
    assert Detector.from_file(tiny, backend="torch").backend == "torch"


def test_backend_auto_picks_the_faster_runtime_by_the_measured_rule(tiny, onnx_file, monkeypatch):
    """auto: .onnx -> onnxruntime; a .pt -> torch on CUDA, for bf16/fp16, or where torch runs bf16
    natively (AMX); onnxruntime fp32 on a CPU without native bf16 (README "Which backend where")."""
    import sys

    from rtm3d_core.inference import backends
    assert backends.choose_backend("auto", onnx_file, "cpu")[0] == "onnxruntime"
    assert backends.choose_backend("torch", tiny, "cpu") == ("torch", "")
    assert backends.choose_backend("auto", tiny, "cuda:0")[0] == "torch"
    assert backends.choose_backend("auto", tiny, "cpu", "bf16")[0] == "torch"
    monkeypatch.setattr(backends, "resolve_precision", lambda name, device: resolve_precision(
        name, device, bf16_supported=lambda: True))
    kind, why = backends.choose_backend("auto", tiny, "cpu")
    assert kind == "torch" and "native bf16" in why
    monkeypatch.setattr(backends, "resolve_precision", lambda name, device: resolve_precision(
        name, device, bf16_supported=lambda: False))
    kind, why = backends.choose_backend("auto", tiny, "cpu")
    assert kind == "onnxruntime" and "without native bf16" in why
    det = Detector.from_file(tiny)
    assert det.backend == "onnxruntime" and "auto: onnxruntime" in det.backend_description
    monkeypatch.setitem(sys.modules, "onnxruntime", None)  # not installed
    assert backends.choose_backend("auto", tiny, "cpu")[0] == "torch"


def test_onnxruntime_threads_follow_torch(onnx_file):
    before = torch.get_num_threads()
    try:
        torch.set_num_threads(1)
        runner = OnnxRunner(onnx_file)
        assert runner.threads == 1 and runner.session.get_session_options().intra_op_num_threads == 1
        assert "1 thread)" in runner.describe()
        assert OnnxRunner(onnx_file, threads=2).session.get_session_options().intra_op_num_threads == 2
    finally:
        torch.set_num_threads(before)


def test_provider_choice_prefers_gpus(onnx_file):
    assert choose_providers(["CPUExecutionProvider"]) == ["CPUExecutionProvider"]
    assert choose_providers(["AzureExecutionProvider", "CPUExecutionProvider", "CUDAExecutionProvider"]) == [
        "CUDAExecutionProvider", "CPUExecutionProvider"]
    assert choose_providers(["CPUExecutionProvider", "CUDAExecutionProvider", "TensorrtExecutionProvider"]) == [
        "TensorrtExecutionProvider", "CUDAExecutionProvider", "CPUExecutionProvider"]
    with pytest.raises(BackendError, match="NoSuchExecutionProvider.*not installed"):
        OnnxRunner(onnx_file, providers=["NoSuchExecutionProvider"])
    import onnxruntime

    if "CUDAExecutionProvider" not in onnxruntime.get_available_providers():  # the pinned CPU wheel
        with pytest.raises(BackendError, match="device cuda asked.*onnxruntime-gpu"):
            OnnxRunner(onnx_file, device="cuda")


def test_backend_errors_are_one_line(tiny, onnx_file, tmp_path):
    with pytest.raises(BackendError, match="backend torch needs a .pt"):
        Detector.from_file(onnx_file, backend="torch")
    with pytest.raises(BackendError, match="unknown backend"):
        resolve_backend("tensorflow", tiny)
    with pytest.raises(PrecisionError, match="onnxruntime"):
        Detector.from_file(onnx_file, precision="bf16")
    with pytest.raises(ExportError, match="no such file"):
        Detector.from_file(tmp_path / "missing.onnx")
    garbage = tmp_path / "garbage.onnx"
    garbage.write_bytes(b"not a protobuf at all")
    with pytest.raises(BackendError, match="garbage.onnx: onnxruntime cannot load") as err:
        Detector.from_file(garbage)
    assert "\n" not in str(err.value)
    # a valid ONNX file that is not an RTM3D export
    import onnx
    from onnx import TensorProto, helper

    graph = helper.make_graph([helper.make_node("Relu", ["x"], ["y"])], "g",
                              [helper.make_tensor_value_info("x", TensorProto.FLOAT, [1, 3, 32, 32])],
                              [helper.make_tensor_value_info("y", TensorProto.FLOAT, [1, 3, 32, 32])])
    foreign = tmp_path / "foreign.onnx"
    onnx.save(helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)], ir_version=8), foreign)
    with pytest.raises(ExportError, match="foreign.onnx: not an RTM3D export"):
        Detector.from_file(foreign)


def test_cli_bad_checkpoint_exits_non_zero_with_one_line(tmp_path):
    missing = tmp_path / "missing.pt"
    proc = subprocess.run([sys.executable, "-m", "rtm3d_core.cli.export", str(missing), str(tmp_path / "out.onnx")],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 1
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and str(missing) in lines[0] and "no such file" in lines[0]
    assert not (tmp_path / "out.onnx").exists()


def test_cli_bad_output_folder_is_one_line(tiny, tmp_path, capsys):
    assert export_main([str(tiny), str(tmp_path / "nope" / "out.onnx")]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "does not exist" in err[0]


def test_export_bytes_are_an_rtm3d_model(tiny):
    import onnx

    proto = onnx.load_from_string(export_checkpoint(tiny))
    keys = {p.key for p in proto.metadata_props}
    assert {"rtm3d_format", "rtm3d_config", "rtm3d_class_names", "rtm3d_dim_stats", "rtm3d_checkpoint"} <= keys
    assert [i.name for i in proto.graph.input] == ["images"]
    dims = [d.dim_value for d in proto.graph.input[0].type.tensor_type.shape.dim]
    assert dims == [1, 3, H, W]


def test_int8_static_quantisation_keeps_metadata_and_roughly_the_outputs(tiny, onnx_file):
    from rtm3d_core.deploy.quantize import quantize_static_bytes, synthetic_calibration

    calibration = synthetic_calibration((W, H), frames=2, seed=5)
    assert calibration[0].shape == (1, 3, H, W) and calibration[0].dtype == np.float32
    int8 = quantize_static_bytes(onnx_file.read_bytes(), calibration)
    runner = OnnxRunner(int8)
    assert runner.describe().startswith("onnxruntime int8 static (convolutions)")
    assert runner.metadata["rtm3d_config"] == OnnxRunner(onnx_file).metadata["rtm3d_config"]
    x = torch.from_numpy(calibration[1])
    ref, got = OnnxRunner(onnx_file)(x), runner(x)
    for name in ref:  # rounded, not wrong: the maps still agree closely in shape
        a, b = ref[name].flatten().numpy(), got[name].flatten().numpy()
        assert np.corrcoef(a, b)[0, 1] > 0.9, name


def test_fixed_shape_export_keeps_its_input_size_under_focal_normalisation(tiny, onnx_file, P2):
    det = Detector.from_file(onnx_file)
    assert det.camera_normalization.value == "focal"
    wide = np.array([[640.0, 0.0, 639.5, 0.0], [0.0, 640.0, 359.5, 0.0], [0.0, 0.0, 1.0, 0.0]])
    t = det.input_transform((1280, 720), wide)
    assert t.input_size == det.input_size  # cropped/padded to the graph's shape
    assert t.projection_to_input(wide)[0, 0] == pytest.approx(det.training_camera.fx)
    image = np.zeros((720, 1280, 3), np.uint8)
    x, _ = det.preprocess(image, wide)
    assert tuple(x.shape[-2:][::-1]) == det.input_size
    dets, _ = det.detect(image, wide)  # runs: no shape error from ONNX Runtime
    assert isinstance(dets, list)


def test_a_corrupted_export_is_refused_at_load(onnx_file, tmp_path):
    """4 KB overwritten in the middle of the weights (0xFF bytes are NaN as float32): refused, naming
    the weight; on today's main this loaded and every output was NaN."""
    from rtm3d_core.deploy.export import ExportError

    data = bytearray(onnx_file.read_bytes())
    middle = len(data) // 2
    data[middle:middle + 4096] = b"\xff" * 4096
    bad = tmp_path / "corrupt.onnx"
    bad.write_bytes(bytes(data))
    with pytest.raises(ExportError, match="non-finite value") as err:
        Detector.from_file(bad)
    assert str(bad) in str(err.value) and "\n" not in str(err.value)


def test_metadata_on_another_graph_is_refused_at_load(tmp_path):
    """An export's metadata pasted onto a graph of another class count: refused at load, not a reshape
    error on every frame."""
    import onnx

    from rtm3d_core.deploy.export import ExportError

    one = make_tiny_checkpoint(tmp_path / "one.pt", (W, H))
    data = read_checkpoint(one)
    data["config"]["model"]["class_names"] = ["Car"]
    data["class_names"] = ["Car"]
    data["dim_stats"] = {k: (v[:1] if k != "class_names" else ["Car"]) for k, v in data["dim_stats"].items()}
    for key in [k for k in data["state_dict"] if k.startswith("heads.main_center.") and "out" in k]:
        data["state_dict"][key] = data["state_dict"][key][:1]
    car = tmp_path / "car.pt"
    write_payload(str(car), data)
    assert export_main([str(one), str(tmp_path / "one.onnx")]) == 0
    assert export_main([str(car), str(tmp_path / "car.onnx")]) == 0
    graph = onnx.load(str(tmp_path / "car.onnx"))
    meta = {p.key: p.value for p in onnx.load(str(tmp_path / "one.onnx")).metadata_props}
    del graph.metadata_props[:]
    for k, v in meta.items():
        graph.metadata_props.add(key=k, value=v)
    onnx.save(graph, str(tmp_path / "mixed.onnx"))
    with pytest.raises(ExportError, match="main_center"):
        Detector.from_file(tmp_path / "mixed.onnx")
