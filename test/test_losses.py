"""Losses: focal loss, masked regressions, multi-bin orientation, and overfitting one image."""
import numpy as np
import torch

from rtm3d_core.core import geometry
from rtm3d_core.core.config import LossConfig, ModelConfig, TargetConfig
from rtm3d_core.core.encoding import DimensionStats, encode_alpha, normalize_image, orientation_vector
from rtm3d_core.training.losses import RTM3DLoss, focal_loss, gather_at, multibin_loss
from rtm3d_core.model import build_model
from rtm3d_core.training.targets import ObjectLabels, build_targets, collate_targets

torch.set_num_threads(1)

W, H = 256, 96
P = np.array([[150.0, 0.0, 127.5, 0.0], [0.0, 150.0, 47.5, 0.0], [0.0, 0.0, 1.0, 0.0]])
STATS = DimensionStats.defaults(("Car", "Pedestrian", "Cyclist"))
TCFG = TargetConfig(area_min=100.0, area_max=20000.0)


def _labels():
    return ObjectLabels([0], [[1.5, 1.6, 3.9]], [[1.0, 1.5, 12.0]], [0.4])


def _targets(labels=None):
    return collate_targets([build_targets(labels or _labels(), P, (W, H), STATS, TCFG, 3)])


def _logit(p):
    p = torch.as_tensor(p).clamp(1e-6, 1 - 1e-6)
    return torch.log(p / (1 - p))


def _ideal_heatmap(t):
    """The focal loss's minimiser: certain at the peaks, zero elsewhere (not the Gaussian itself)."""
    return torch.where(t == 1, torch.tensor(12.0), torch.tensor(-12.0))


def _perfect_outputs(t):
    """Network outputs that reproduce the targets exactly at the object cells."""
    b, m = t["mask"].shape
    hw = (H // 4, W // 4)

    def scatter(values, idx, ch):
        out = torch.zeros(b, ch, hw[0] * hw[1])
        out.scatter_(2, idx.long()[:, None, :].expand(b, ch, idx.shape[1]), values.transpose(1, 2))
        return out.reshape(b, ch, *hw)

    idx = t["indices"]
    ori = torch.from_numpy(orientation_vector(t["alpha"].numpy().reshape(-1), logit=30.0)).reshape(b, m, 8)
    vidx = t["vertex_indices"].reshape(b, -1)
    return {
        "main_center": _ideal_heatmap(t["main_center"]),
        "vertex_heatmap": _ideal_heatmap(t["vertex_heatmap"]),
        "vertex_coords": scatter(t["vertex_coords"], idx, 18),
        "center_offset": scatter(t["center_offset"], idx, 2),
        "vertex_offset": scatter(t["vertex_offset"].reshape(b, -1, 2), vidx, 2),
        "dimensions": scatter(t["dimensions"], idx, 3),
        "orientation": scatter(ori, idx, 8),
        "depth": scatter(t["depth"][..., None], idx, 1),
    }


def test_focal_loss_properties():
    t = _targets()["main_center"]
    perfect = focal_loss(_ideal_heatmap(t), t)
    # Predicting the Gaussian itself is penalised only lightly near the peak (penalty reduction).
    assert perfect < focal_loss(_logit(t), t) < 0.2
    blank = focal_loss(torch.full_like(t, -2.19), t)
    assert perfect < 1e-3 < blank
    # Normalised by the number of positives: two copies of the image give the same loss.
    torch.testing.assert_close(focal_loss(torch.full_like(t, -2.19).repeat(2, 1, 1, 1), t.repeat(2, 1, 1, 1)), blank)
    # Predicting the peak off by one cell costs more than predicting it right.
    shifted = torch.roll(t, 1, dims=-1)
    assert focal_loss(_ideal_heatmap(shifted), t) > 1.0 > 1000 * perfect
    # No positives at all: only the negative term, finite.
    assert torch.isfinite(focal_loss(torch.zeros(1, 1, 4, 4), torch.zeros(1, 1, 4, 4)))


def test_gather_at():
    f = torch.arange(2 * 3 * 4 * 5, dtype=torch.float32).reshape(2, 3, 4, 5)
    idx = torch.tensor([[0, 7], [19, 3]])
    g = gather_at(f, idx)
    assert g.shape == (2, 2, 3)
    torch.testing.assert_close(g[0, 1], f[0, :, 1, 2])
    torch.testing.assert_close(g[1, 0], f[1, :, 3, 4])


def test_multibin_loss():
    alpha = np.array([-2.9, -1.0, 0.1, 0.45, 2.0, 3.1])
    bins, res = encode_alpha(alpha)
    assert bins.sum(1).min() >= 1  # every angle is in at least one bin
    assert bins[2].tolist() == [1, 1]  # near 0 the bins overlap
    pred = torch.from_numpy(orientation_vector(alpha, logit=30.0))[None]
    b, r, m = torch.from_numpy(bins)[None], torch.from_numpy(res)[None], torch.ones(1, len(alpha))
    assert multibin_loss(pred, b, r, m) < 1e-6
    wrong = torch.from_numpy(orientation_vector(alpha + 1.0, logit=30.0))[None]
    assert multibin_loss(wrong, b, r, m) > 0.3
    # Masked-out objects do not count.
    assert multibin_loss(wrong, b, r, torch.zeros_like(m)) == 0


def test_rtm3d_loss_perfect_prediction_and_disabled_heads():
    t = _targets()
    out = _perfect_outputs(t)
    crit = RTM3DLoss(LossConfig())
    total, parts = crit(out, t)
    assert set(parts) == set(out) | {"total"}
    for name, value in parts.items():
        assert value < 1e-3, (name, value)
    # Perturbing one regression head raises exactly that part, weighted into the total.
    out2 = dict(out, depth=out["depth"] + 1.0)
    total2, parts2 = crit(out2, t)
    assert abs(parts2["depth"] - 1.0) < 1e-4
    assert abs(parts2["total"] - parts["total"] - crit.config.depth * 1.0) < 1e-3
    # Disabled heads (absent from the outputs) contribute nothing.
    fundamental = {k: out2[k] for k in ("main_center", "vertex_heatmap", "vertex_coords")}
    _, parts3 = crit(fundamental, t)
    assert set(parts3) == {"main_center", "vertex_heatmap", "vertex_coords", "total"}
    # Padding objects are ignored: junk in their slots changes nothing.
    t_junk = {k: v.clone() for k, v in t.items()}
    t_junk["dimensions"][:, 1:] = 100.0
    t_junk["vertex_coords"][:, 1:] = 100.0
    assert crit(out2, t_junk)[1] == parts2


def test_model_overfits_one_image():
    torch.manual_seed(0)
    labels = _labels()
    targets = _targets(labels)
    img = np.random.default_rng(0).integers(0, 255, (H, W, 3), dtype=np.uint8)
    b = geometry.projected_box2d(P, labels.location, labels.dimensions, labels.rotation_y, (W, H))[0].astype(int)
    img[b[1] : b[3], b[0] : b[2]] = (200, 30, 30)  # an object the net can see
    x = torch.from_numpy(normalize_image(img))[None]
    model = build_model(ModelConfig(backbone="resnet18", head_width=32, input_size=(W, H)))
    # 1e-3 rather than the paper's 2e-4: the paper's rate is for a 300-epoch schedule.
    opt = torch.optim.Adam(model.parameters(), lr=1e-3)
    crit = RTM3DLoss(LossConfig())
    history = []
    for _ in range(100):
        loss, parts = crit(model(x), targets)
        opt.zero_grad()
        loss.backward()
        opt.step()
        history.append(parts)
    first, last = history[0], history[-1]
    assert last["total"] < 0.1 * first["total"], (first["total"], last["total"])
    for name in ("main_center", "vertex_heatmap", "vertex_coords", "depth"):
        assert last[name] < 0.5 * first[name], name
    model.eval()
    with torch.no_grad():
        hm = torch.sigmoid(model(x)["main_center"][0, 0])
    assert int(hm.argmax()) == int(targets["indices"][0, 0])
    assert float(hm.max()) > 0.4  # above the paper's decode threshold
