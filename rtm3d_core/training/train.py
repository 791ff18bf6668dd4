"""Training: the paper's recipe (Adam 2e-4, x0.1 steps, flip augmentation) with the tools users expect.

Progress bar, periodic validation with the KITTI evaluator, a CSV log and a PNG of loss and AP
curves, single-file checkpoints (``last.pt`` every epoch, ``best.pt`` on the validation metric) with
resume, seeding, DataLoader workers, ImageNet backbone weights, and multi-GPU through
DistributedDataParallel when launched with ``torchrun`` (gloo on CPU, nccl on CUDA).

Precision (``TrainOptions.precision``, rtm3d_core.core.precision): ``auto`` trains in bf16 autocast with
channels_last on a CPU with native bf16 (AMX / AVX512-BF16; about 4x fp32 on the development machine)
and in the CUDA device's AMP dtype on a GPU. Weights, optimiser state and checkpoints stay fp32; the
losses are computed from fp32 outputs; a GradScaler is used for fp16 only (bf16 has fp32's range).

Data: a step must not wait for its batch. ``cache_images`` decodes and resizes every image once to
the network input's scale into shared memory (what the 2-core machine needs once the network runs in
bf16); each epoch logs the share of the step time spent waiting for data (``data_wait``).
"""
from __future__ import annotations

import copy
import csv
import hashlib
import logging
import math
import os
import random
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Dict, List, Optional, Tuple

import numpy as np
import torch
import torch.distributed as dist
from torch.utils.data import DataLoader, DistributedSampler
from tqdm import tqdm

from rtm3d_core.deploy.checkpoint import check_finite, load_checkpoint, read_checkpoint, resolve_device, save_checkpoint
from rtm3d_core.core.data_domain import data_domain_of
from rtm3d_core.inference.exposure import EXTRA_KEY as EXPOSURE_KEY, measure_reference
from rtm3d_core.core.config import RTM3DConfig
from rtm3d_core.training.data import KittiDataset, collate
from rtm3d_core.inference.decode import decode_image
from rtm3d_core.core.detection import detections_to_kitti
from rtm3d_core.evaluation import evaluate_objects, moderate_ap
from rtm3d_core.training.losses import RTM3DLoss
from rtm3d_core.model.build import build_model
from rtm3d_core.core.precision import Precision, resolve_precision
from rtm3d_core.core.preprocess import fit_transform
from rtm3d_core.core.training_camera import EXTRA_KEY as TRAINING_CAMERA_KEY
from rtm3d_core.training.dataset_camera import measure_training_camera

log = logging.getLogger("rtm3d.train")

# The validation figure that picks best.pt: the demo target's metric.
BEST_METRIC = ("loose", "Car", "bev", "R40", 1)


@dataclass
class TrainOptions:
    """Where and how to train; the model/loss/target/train hyper-parameters live in RTM3DConfig."""

    data: Path
    out: Path
    train_split: Optional[str] = "train"
    val_split: Optional[str] = "val"
    device: str = "cpu"
    resume: Optional[Path] = None
    backbone_weights: Optional[Path] = None
    val_every: int = 1
    precision: str = "auto"  # auto | fp32 | bf16 | fp16 (rtm3d_core.core.precision)
    # Start from these weights (matching names and shapes; the rest stays freshly initialised), with
    # a fresh optimiser and schedule: fine-tuning or a changed head, unlike ``resume``.
    init_from: Optional[Path] = None
    cache_images: bool = True
    # At the end, measure the solver's sigmas on the validation split (rtm3d_core.training.calibrate) and
    # store them in last.pt and best.pt.
    calibrate: bool = True
    max_steps: Optional[int] = None  # stop after this many steps of this run (smoke runs, tests)
    progress: bool = True
    val_frames: Optional[int] = None  # validate on the first N frames only
    # TrainConfig fields set explicitly by the caller; with ``resume`` they replace the saved ones.
    schedule_overrides: Tuple[str, ...] = ("epochs",)
    # What the training data is, recorded in every checkpoint (checkpoint.DATA_DOMAINS); None = from
    # the data: 'synthetic' when rtm3d-synth marked the folder, else 'custom'.
    data_domain: Optional[str] = None


def seed_everything(seed: int) -> None:
    random.seed(seed)
    np.random.seed(seed % (2**32))
    torch.manual_seed(seed)


def _distributed() -> bool:
    return int(os.environ.get("WORLD_SIZE", "1")) > 1


def _rank() -> int:
    return dist.get_rank() if dist.is_available() and dist.is_initialized() else 0


def _metric(result, key=BEST_METRIC) -> float:
    setting, cls, metric, recall, difficulty = key
    return moderate_ap(result, setting, cls, metric, recall, difficulty)


@torch.inference_mode()
def validate(model: torch.nn.Module, dataset: KittiDataset, config: RTM3DConfig, dim_stats,
             device: torch.device, batch_size: int = 4, limit: Optional[int] = None, progress: bool = False,
             precision: Optional[Precision] = None):
    """Detect on a split and score it with the KITTI evaluator: the evaluator's result dict."""
    model.eval()
    precision = precision or resolve_precision("fp32", device)
    n = len(dataset) if limit is None else min(limit, len(dataset))
    gts, preds = [], []
    indices = list(range(n))
    bar = tqdm(total=n, desc="validate", leave=False, disable=not progress)
    for start in range(0, n, batch_size):
        items = [dataset[i] for i in indices[start:start + batch_size]]
        images = torch.stack([it[0] for it in items]).to(device)
        outputs = precision.run(model, images)
        for j, (_, _, meta) in enumerate(items):
            single = {k: v[j:j + 1] for k, v in outputs.items()}
            transform = fit_transform(meta.image_size, tuple(config.model.input_size))
            dets = decode_image(single, meta.P, transform, config.model.class_names, dim_stats,
                                config.decode, config.solver)
            preds.append(detections_to_kitti(dets))
            gts.append(dataset.labels(indices[start + j]))
        bar.update(len(items))
    bar.close()
    return evaluate_objects(gts, preds)


def _plot(history: List[Dict[str, float]], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(11, 4))
    epochs = [r["epoch"] for r in history]
    for key in sorted(k for k in history[-1] if k.startswith("loss/")):
        ax1.plot(epochs, [r.get(key, math.nan) for r in history], label=key[5:])
    ax1.set_yscale("log")
    ax1.set_xlabel("epoch")
    ax1.set_title("training loss (epoch mean)")
    ax1.legend(fontsize=7)
    val = [r for r in history if "val/loose_Car_bev_R40_mod" in r]
    for key in sorted({k for r in val for k in r if k.startswith("val/")}):
        ax2.plot([r["epoch"] for r in val], [r[key] for r in val], marker="o", label=key[4:])
    ax2.set_xlabel("epoch")
    ax2.set_ylabel("AP (%)")
    ax2.set_title("validation")
    if val:
        ax2.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def _write_csv(history: List[Dict[str, float]], path: Path) -> None:
    keys = sorted({k for r in history for k in r}, key=lambda k: (k != "epoch", k != "step", k))
    with open(path, "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=keys)
        writer.writeheader()
        for r in history:
            writer.writerow(r)


def _val_row(result) -> Dict[str, float]:
    row = {}
    for cls in ("Car", "Pedestrian", "Cyclist"):
        for setting, metric in (("loose", "bev"), ("loose", "3d"), ("strict", "3d")):
            if cls != "Car" and setting == "strict":
                continue
            row[f"val/{setting}_{cls}_{metric}_R40_mod"] = _metric(result, (setting, cls, metric, "R40", 1))
    return row


def load_matching_weights(model: torch.nn.Module, path: Path) -> Tuple[int, int]:
    """Copy the tensors of checkpoint ``path`` whose names and shapes match ``model``'s; logs one
    line with what was taken and what was left at its initialisation. Returns (loaded, left)."""
    state = read_checkpoint(path)["state_dict"]
    own = model.state_dict()
    take = {k: v for k, v in state.items() if k in own and tuple(v.shape) == tuple(own[k].shape)}
    check_finite(path, {"state_dict": take})  # NaN weights would only show as a NaN loss, later
    left = sorted(set(own) - set(take))
    model.load_state_dict(take, strict=False)
    log.info("init from %s: %d tensors loaded, %d left initialised%s", path, len(take), len(left),
             f" (e.g. {left[0]})" if left else "")
    return len(take), len(left)


def _calibrate_outputs(model, val_set, config, dim_stats, device, precision, out: Path, options: TrainOptions) -> None:
    """Measure the solver's sigmas of the final weights (last.pt) and of best.pt on the val split."""
    from rtm3d_core.training.calibrate import calibrate_checkpoint, measure
    from rtm3d_core.deploy.checkpoint import update_solver_config

    n = len(val_set) if options.val_frames is None else min(options.val_frames, len(val_set))
    source = f"{n} frames of {options.data}/{options.val_split} (end of training)"
    cal = measure(model, val_set, config, dim_stats, device, precision, limit=options.val_frames, source=source)
    log.info("solver sigmas measured on %s:\n%s", source, cal.table())
    update_solver_config(out / "last.pt", cal.apply(config.solver), out / "last.pt")
    if (out / "best.pt").is_file():
        calibrate_checkpoint(out / "best.pt", options.data, options.val_split, frames=options.val_frames,
                             device=str(device), precision=precision.requested, progress=False)


@dataclass
class _Run:
    """What one training run holds from its set-up to its end (module-private: train() reads top-down)."""

    config: RTM3DConfig
    options: TrainOptions
    device: torch.device
    rank: int
    distributed: bool
    model: torch.nn.Module
    net: torch.nn.Module  # the model, or its DistributedDataParallel wrapper
    dim_stats: object
    train_set: KittiDataset
    val_set: Optional[KittiDataset]
    precision: Precision
    camera_record: Dict[str, object]
    optimizer: torch.optim.Optimizer = None
    scheduler: object = None
    scaler: object = None
    sampler: Optional[DistributedSampler] = None
    loader: Optional[DataLoader] = None
    start_epoch: int = 0
    history: List[Dict[str, float]] = field(default_factory=list)
    best: float = -1.0
    step: int = 0  # optimiser steps, over resumes too
    steps_at_start: int = 0

    @property
    def out(self) -> Path:
        return Path(self.options.out)

    def stopped(self) -> bool:
        return self.options.max_steps is not None and self.step - self.steps_at_start >= self.options.max_steps


def train(config: RTM3DConfig, options: TrainOptions) -> Dict[str, float]:
    """Train; returns the last logged row. Writes everything under ``options.out``; ``config`` and
    ``options`` are left as they were given."""
    run = _set_up(copy.deepcopy(config), options)
    last: Dict[str, float] = {}
    for epoch in range(run.start_epoch, run.config.train.epochs):
        last = _train_epoch(run, epoch)
        if run.rank == 0:
            _end_epoch(run, epoch, last)
        if run.stopped():
            break
    if run.rank == 0 and run.val_set is not None and options.calibrate and run.history:
        _calibrate_outputs(run.model, run.val_set, run.config, run.dim_stats, run.device, run.precision, run.out,
                           options)
    if run.distributed:
        _check_replicas(run.model)
        dist.barrier()
        dist.destroy_process_group()
    return last


def _device(options: TrainOptions, distributed: bool) -> torch.device:
    """The device of this process: under torchrun on CUDA, the GPU of its LOCAL_RANK."""
    if distributed:
        dist.init_process_group(backend="nccl" if options.device.startswith("cuda") else "gloo")
        if options.device.startswith("cuda"):
            return resolve_device(f"cuda:{int(os.environ.get('LOCAL_RANK', '0'))}")
    return resolve_device(options.device)


def _set_up(config: RTM3DConfig, options: TrainOptions) -> _Run:
    """Model, data, precision and optimiser, from a checkpoint (``resume``) or afresh."""
    distributed = _distributed()
    device = _device(options, distributed)
    rank = _rank()
    seed_everything(config.train.seed + rank)
    if rank == 0:
        Path(options.out).mkdir(parents=True, exist_ok=True)
    resumed: Dict[str, object] = {}
    if options.resume is not None:
        model, config, dim_stats, train_set, resumed = _resume(config, options, device)
    else:
        model, dim_stats, train_set = _fresh(config, options, device)
    if options.cache_images:
        train_set.cache_images(progress=options.progress and rank == 0)
    precision = resolve_precision(options.precision, device)
    precision.prepare_model(model)
    log.info("precision %s", precision.describe())
    val_set = None
    if options.val_split:
        val_set = KittiDataset(options.data, options.val_split, config, dim_stats, train=False)
    # The camera the network learns depth and the ground plane for, and the kind of data it saw,
    # stored with every checkpoint.
    camera = measure_training_camera(options.data, options.train_split, config.model.input_size)
    if rank == 0:
        log.info("%s", camera.describe())
    record = {TRAINING_CAMERA_KEY: camera.to_dict(), "data_domain": options.data_domain or data_domain_of(options.data),
              EXPOSURE_KEY: _exposure_reference(train_set).to_dict()}
    net = model
    if distributed:
        net = torch.nn.parallel.DistributedDataParallel(model,
                                                        device_ids=[device.index] if device.type == "cuda" else None)
    run = _Run(config, options, device, rank, distributed, model, net, dim_stats, train_set, val_set, precision, record)
    run.history = list(resumed.get("history", []))
    run.start_epoch = int(resumed.get("epoch", -1)) + 1
    run.best = float(resumed.get("best", -1.0))
    run.step = run.steps_at_start = int(run.history[-1].get("step", 0)) if run.history else 0
    _make_optimiser(run, resumed.get("optimizer"))
    _make_loader(run)
    return run


def _exposure_reference(train_set: KittiDataset):
    """The training images' brightness and contrast (rtm3d_core.inference.exposure), from at most 1000 of them."""
    step = max(1, len(train_set) // 1000)
    return measure_reference(train_set.left_image(i) for i in range(0, len(train_set), step))


def _resume(caller: RTM3DConfig, options: TrainOptions, device: torch.device):
    """(model, config, dim_stats, train_set, extra) of the checkpoint to continue."""
    model, config, dim_stats, extra = load_checkpoint(options.resume, device=device)
    # The schedule fields given on the command line (epochs, lr, lr steps) override the
    # checkpoint's, so a finished run can be extended; everything else continues as saved.
    for name in options.schedule_overrides:
        setattr(config.train, name, getattr(caller.train, name))
    log.info("resumed %s at epoch %d", options.resume, int(extra.get("epoch", -1)) + 1)
    train_set = KittiDataset(options.data, options.train_split, config, dim_stats, train=True, seed=config.train.seed)
    return model, config, dim_stats, train_set, extra


def _fresh(config: RTM3DConfig, options: TrainOptions, device: torch.device):
    """(model, dim_stats, train_set) of a new run: statistics measured on the training split."""
    train_set = KittiDataset(options.data, options.train_split, config, train=True, seed=config.train.seed)
    dim_stats, (a_min, a_max) = train_set.statistics()
    # The paper's sigma rule is defined by the data's 2D box areas, in network-input pixels.
    s = fit_transform(train_set.image_size(0), tuple(config.model.input_size)).scale
    config.target.area_min, config.target.area_max = a_min * s * s, max(a_max * s * s, a_min * s * s + 1.0)
    train_set.dim_stats = dim_stats
    model = build_model(config.model, backbone_weights=options.backbone_weights)
    if options.init_from is not None:
        load_matching_weights(model, options.init_from)
    return model.to(device), dim_stats, train_set


def _make_optimiser(run: _Run, state: Optional[dict]) -> None:
    tc = run.config.train
    run.optimizer = torch.optim.Adam(run.model.parameters(), lr=tc.learning_rate)
    if state is not None:
        run.optimizer.load_state_dict(state)
    # The learning rate is a function of the epoch alone (x gamma at each of lr_steps), so a resumed
    # run - even with a changed schedule - picks up exactly where that schedule says it is.
    for group in run.optimizer.param_groups:
        group["initial_lr"] = tc.learning_rate
        # (milestones before start_epoch; the scheduler applies one at start_epoch itself on creation)
        group["lr"] = tc.learning_rate * tc.lr_gamma ** sum(run.start_epoch > m for m in tc.lr_steps)
    run.scheduler = torch.optim.lr_scheduler.MultiStepLR(run.optimizer, milestones=list(tc.lr_steps),
                                                         gamma=tc.lr_gamma, last_epoch=run.start_epoch - 1)
    # bf16 has fp32's exponent range: only fp16 needs loss scaling.
    run.scaler = torch.amp.GradScaler(run.device.type, enabled=run.precision.name == "fp16")


def _make_loader(run: _Run) -> None:
    tc = run.config.train
    run.sampler = DistributedSampler(run.train_set, shuffle=True, seed=tc.seed) if run.distributed else None
    run.loader = DataLoader(
        run.train_set, batch_size=tc.batch_size, shuffle=run.sampler is None, sampler=run.sampler,
        collate_fn=collate, num_workers=tc.num_workers, drop_last=len(run.train_set) >= tc.batch_size * 2,
        generator=torch.Generator().manual_seed(tc.seed),
        # Not persistent: workers hold a copy of the dataset, and set_epoch must reach them.
        persistent_workers=False, pin_memory=run.device.type == "cuda",
    )


def _train_epoch(run: _Run, epoch: int) -> Dict[str, float]:
    """One pass over the training data (or up to ``max_steps``): the epoch's log row."""
    tc = run.config.train
    run.train_set.set_epoch(epoch)
    if run.sampler is not None:
        run.sampler.set_epoch(epoch)
    run.net.train()
    criterion = RTM3DLoss(run.config.loss)
    sums: Dict[str, float] = {}
    count, data_wait = 0, 0.0
    t0 = t_ready = time.perf_counter()
    bar = tqdm(run.loader, desc=f"epoch {epoch + 1}/{tc.epochs}", disable=not run.options.progress or run.rank != 0,
               dynamic_ncols=True)
    for images, targets, _ in bar:
        data_wait += time.perf_counter() - t_ready  # time this step waited for its batch
        images = images.to(run.device, non_blocking=True)
        targets = {k: v.to(run.device, non_blocking=True) for k, v in targets.items()}
        outputs = run.precision.run(run.net, images)  # fp32 outputs: the losses are computed in fp32
        loss, parts = criterion(outputs, targets)
        run.optimizer.zero_grad(set_to_none=True)
        run.scaler.scale(loss).backward()
        run.scaler.step(run.optimizer)
        run.scaler.update()
        for k, v in parts.items():
            sums[k] = sums.get(k, 0.0) + float(v)
        count += 1
        run.step += 1
        bar.set_postfix(loss=f"{loss.item():.3f}", lr=f"{run.optimizer.param_groups[0]['lr']:.1e}")
        t_ready = time.perf_counter()
        if run.stopped():
            break
    seconds = time.perf_counter() - t0
    # The lr this epoch trained with (read before the step, which sets the next epoch's).
    row = {"epoch": epoch + 1, "step": run.step, "lr": run.optimizer.param_groups[0]["lr"],
           "seconds": seconds, "data_wait": data_wait / max(seconds, 1e-9),
           "images_per_s": count * tc.batch_size / max(seconds, 1e-9)}
    run.scheduler.step()
    row.update({f"loss/{k}": v / max(count, 1) for k, v in sums.items()})
    return row


def _end_epoch(run: _Run, epoch: int, row: Dict[str, float]) -> None:
    """Rank 0: validation when due (best.pt on a new best), last.pt, the CSV log and the curves."""
    last_epoch = epoch + 1 == run.config.train.epochs or run.stopped()
    if run.val_set is not None and ((epoch + 1) % run.options.val_every == 0 or last_epoch):
        result = validate(run.model, run.val_set, run.config, run.dim_stats, run.device,
                          limit=run.options.val_frames, progress=run.options.progress, precision=run.precision)
        row.update(_val_row(result))
        metric = _metric(result)
        if metric > run.best:
            run.best = metric
            save_checkpoint(run.out / "best.pt", run.model, run.config, run.dim_stats,
                            {"epoch": epoch, "best": run.best, "metric": list(BEST_METRIC), **run.camera_record})
    run.history.append(row)
    extra = {"epoch": epoch, "history": run.history, "best": run.best,
             "optimizer": run.optimizer.state_dict(), **run.camera_record}
    save_checkpoint(run.out / "last.pt", run.model, run.config, run.dim_stats, extra)
    _write_csv(run.history, run.out / "log.csv")
    _plot(run.history, run.out / "curves.png")
    log.info("epoch %d: %s", epoch + 1, ", ".join(f"{k}={v:.4g}" for k, v in row.items() if k != "epoch"))


def weights_digest(model: torch.nn.Module) -> str:
    """sha256 of the learnable weights, in name order: equal digests, bit-identical weights."""
    h = hashlib.sha256()
    for name, value in sorted(model.named_parameters()):
        h.update(name.encode())
        h.update(value.detach().cpu().contiguous().numpy().tobytes())
    return h.hexdigest()


def _check_replicas(model: torch.nn.Module) -> None:
    """DistributedDataParallel keeps every rank's weights identical; a rank that diverged (a
    non-deterministic kernel, a skipped step) would make rank 0's checkpoint one of several models.
    RuntimeError if they differ; else one log line with the digest (BatchNorm's running statistics
    stay per rank, as in plain DDP, and are not compared)."""
    digests: List[Optional[str]] = [None] * dist.get_world_size()
    dist.all_gather_object(digests, weights_digest(model))
    if len(set(digests)) != 1:
        raise RuntimeError(f"DDP ranks ended with different weights: {digests}")
    if _rank() == 0:
        log.info("the %d ranks' weights agree (sha256 %s)", len(digests), digests[0])
