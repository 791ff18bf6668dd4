"""Training: the paper's recipe (Adam 2e-4, x0.1 steps, flip augmentation) with the tools users expect.

Progress bar, periodic validation with the KITTI evaluator, a CSV log and a PNG of loss and AP
curves, single-file checkpoints (``last.pt`` every epoch, ``best.pt`` on the validation metric) with
resume, seeding, DataLoader workers, ImageNet backbone weights, and multi-GPU through
DistributedDataParallel when launched with ``torchrun`` (gloo on CPU, nccl on CUDA).

Precision (``TrainOptions.precision``, rtm3d_core.precision): ``auto`` trains in bf16 autocast with
channels_last on a CPU with native bf16 (AMX / AVX512-BF16; about 4x fp32 on the development machine)
and in the CUDA device's AMP dtype on a GPU. Weights, optimiser state and checkpoints stay fp32; the
losses are computed from fp32 outputs; a GradScaler is used for fp16 only (bf16 has fp32's range).

Data: a step must not wait for its batch. ``cache_images`` decodes and resizes every image once to
the network input's scale into shared memory (what the 2-core machine needs once the network runs in
bf16); each epoch logs the share of the step time spent waiting for data (``data_wait``).
"""
from __future__ import annotations

import csv
import logging
import math
import os
import random
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Dict, List, Optional, Tuple

import numpy as np
import torch
import torch.distributed as dist
from torch.utils.data import DataLoader, DistributedSampler
from tqdm import tqdm

from .checkpoint import check_finite, load_checkpoint, read_checkpoint, resolve_device, save_checkpoint
from .config import RTM3DConfig
from .data import KittiDataset, collate
from .decode import decode_image
from .detection import detections_to_kitti
from .evaluation import evaluate_objects
from .losses import RTM3DLoss
from .model.build import build_model
from .precision import Precision, resolve_precision
from .preprocess import fit_transform
from .training_camera import EXTRA_KEY as TRAINING_CAMERA_KEY, measure_training_camera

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
    precision: str = "auto"  # auto | fp32 | bf16 | fp16 (rtm3d_core.precision)
    # Start from these weights (matching names and shapes; the rest stays freshly initialised), with
    # a fresh optimiser and schedule: fine-tuning or a changed head, unlike ``resume``.
    init_from: Optional[Path] = None
    cache_images: bool = True
    # At the end, measure the solver's sigmas on the validation split (rtm3d_core.calibrate) and
    # store them in last.pt and best.pt.
    calibrate: bool = True
    max_steps: Optional[int] = None  # stop after this many steps of this run (smoke runs, tests)
    progress: bool = True
    val_frames: Optional[int] = None  # validate on the first N frames only
    # TrainConfig fields set explicitly by the caller; with ``resume`` they replace the saved ones.
    schedule_overrides: Tuple[str, ...] = ("epochs",)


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
    value = result[setting][cls][metric][recall][difficulty]
    return float(value) if value is not None else 0.0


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
    from .calibrate import calibrate_checkpoint, measure
    from .checkpoint import update_solver_config

    n = len(val_set) if options.val_frames is None else min(options.val_frames, len(val_set))
    source = f"{n} frames of {options.data}/{options.val_split} (end of training)"
    cal = measure(model, val_set, config, dim_stats, device, precision, limit=options.val_frames, source=source)
    log.info("solver sigmas measured on %s:\n%s", source, cal.table())
    update_solver_config(out / "last.pt", cal.apply(config.solver), out / "last.pt")
    if (out / "best.pt").is_file():
        calibrate_checkpoint(out / "best.pt", options.data, options.val_split, frames=options.val_frames,
                             device=str(device), precision=precision.requested, progress=False)


def train(config: RTM3DConfig, options: TrainOptions) -> Dict[str, float]:
    """Train; returns the last logged row. Writes everything under ``options.out``."""
    distributed = _distributed()
    if distributed:
        backend = "nccl" if options.device.startswith("cuda") else "gloo"
        dist.init_process_group(backend=backend)
        if options.device.startswith("cuda"):
            local = int(os.environ.get("LOCAL_RANK", "0"))
            options.device = f"cuda:{local}"
    rank = _rank()
    device = resolve_device(options.device)
    tc = config.train
    seed_everything(tc.seed + rank)
    out = Path(options.out)
    if rank == 0:
        out.mkdir(parents=True, exist_ok=True)

    start_epoch, history, best, optimizer_state = 0, [], -1.0, None
    if options.resume is not None:
        caller = config.train
        model, config, dim_stats, extra = load_checkpoint(options.resume, device=device)
        # The schedule fields given on the command line (epochs, lr, lr steps) override the
        # checkpoint's, so a finished run can be extended; everything else continues as saved.
        for name in options.schedule_overrides:
            setattr(config.train, name, getattr(caller, name))
        tc = config.train
        start_epoch = int(extra.get("epoch", -1)) + 1
        history = list(extra.get("history", []))
        best = float(extra.get("best", -1.0))
        optimizer_state = extra.get("optimizer")
        log.info("resumed %s at epoch %d", options.resume, start_epoch)
        train_set = KittiDataset(options.data, options.train_split, config, dim_stats, train=True, seed=tc.seed)
    else:
        train_set = KittiDataset(options.data, options.train_split, config, train=True, seed=tc.seed)
        dim_stats, (a_min, a_max) = train_set.statistics()
        # The paper's sigma rule is defined by the data's 2D box areas, in network-input pixels.
        first = train_set._image("image_2", train_set.frames[0])
        s = fit_transform((first.shape[1], first.shape[0]), tuple(config.model.input_size)).scale
        config.target.area_min, config.target.area_max = a_min * s * s, max(a_max * s * s, a_min * s * s + 1.0)
        train_set.dim_stats = dim_stats
        model = build_model(config.model, backbone_weights=options.backbone_weights)
        if options.init_from is not None:
            load_matching_weights(model, options.init_from)
        model = model.to(device)
    if options.cache_images:
        train_set.cache_images(progress=options.progress and rank == 0)
    precision = resolve_precision(options.precision, device)
    precision.prepare_model(model)
    log.info("precision %s", precision.describe())
    val_set = None
    if options.val_split:
        val_set = KittiDataset(options.data, options.val_split, config, dim_stats, train=False)
    # The camera the network learns depth and the ground plane for, stored with every checkpoint.
    camera = measure_training_camera(options.data, options.train_split, config.model.input_size)
    if rank == 0:
        log.info("%s", camera.describe())
    camera_record = {TRAINING_CAMERA_KEY: camera.to_dict()}

    criterion = RTM3DLoss(config.loss)
    optimizer = torch.optim.Adam(model.parameters(), lr=tc.learning_rate)
    if optimizer_state is not None:
        optimizer.load_state_dict(optimizer_state)
    # The learning rate is a function of the epoch alone (x gamma at each of lr_steps), so a resumed
    # run - even with a changed schedule - picks up exactly where that schedule says it is.
    for group in optimizer.param_groups:
        group["initial_lr"] = tc.learning_rate
        # (milestones before start_epoch; the scheduler applies one at start_epoch itself on creation)
        group["lr"] = tc.learning_rate * tc.lr_gamma ** sum(start_epoch > m for m in tc.lr_steps)
    scheduler = torch.optim.lr_scheduler.MultiStepLR(optimizer, milestones=list(tc.lr_steps), gamma=tc.lr_gamma,
                                                     last_epoch=start_epoch - 1)
    # bf16 has fp32's exponent range: only fp16 needs loss scaling.
    scaler = torch.amp.GradScaler(device.type, enabled=precision.name == "fp16")
    net = model
    if distributed:
        net = torch.nn.parallel.DistributedDataParallel(model,
                                                        device_ids=[device.index] if device.type == "cuda" else None)
    sampler = DistributedSampler(train_set, shuffle=True, seed=tc.seed) if distributed else None
    generator = torch.Generator().manual_seed(tc.seed)
    loader = DataLoader(
        train_set, batch_size=tc.batch_size, shuffle=sampler is None, sampler=sampler, collate_fn=collate,
        num_workers=tc.num_workers, drop_last=len(train_set) >= tc.batch_size * 2, generator=generator,
        # Not persistent: workers hold a copy of the dataset, and set_epoch must reach them.
        persistent_workers=False, pin_memory=device.type == "cuda",
    )
    step = int(history[-1].get("step", 0)) if history else 0  # optimiser steps, over resumes too
    steps_at_start = step
    last: Dict[str, float] = {}
    for epoch in range(start_epoch, tc.epochs):
        train_set.set_epoch(epoch)
        if sampler is not None:
            sampler.set_epoch(epoch)
        net.train()
        sums: Dict[str, float] = {}
        count = 0
        data_wait = 0.0
        t0 = time.perf_counter()
        bar = tqdm(loader, desc=f"epoch {epoch + 1}/{tc.epochs}", disable=not options.progress or rank != 0,
                   dynamic_ncols=True)
        t_ready = time.perf_counter()
        for images, targets, _ in bar:
            data_wait += time.perf_counter() - t_ready  # time this step waited for its batch
            images = images.to(device, non_blocking=True)
            targets = {k: v.to(device, non_blocking=True) for k, v in targets.items()}
            outputs = precision.run(net, images)  # fp32 outputs: the losses are computed in fp32
            loss, parts = criterion(outputs, targets)
            optimizer.zero_grad(set_to_none=True)
            scaler.scale(loss).backward()
            scaler.step(optimizer)
            scaler.update()
            for k, v in parts.items():
                sums[k] = sums.get(k, 0.0) + float(v)
            count += 1
            step += 1
            bar.set_postfix(loss=f"{loss.item():.3f}", lr=f"{optimizer.param_groups[0]['lr']:.1e}")
            t_ready = time.perf_counter()
            if options.max_steps is not None and step - steps_at_start >= options.max_steps:
                break
        seconds = time.perf_counter() - t0
        # The lr this epoch trained with (read before the step, which sets the next epoch's).
        row = {"epoch": epoch + 1, "step": step, "lr": optimizer.param_groups[0]["lr"],
               "seconds": seconds, "data_wait": data_wait / max(seconds, 1e-9),
               "images_per_s": count * tc.batch_size / max(seconds, 1e-9)}
        scheduler.step()
        row.update({f"loss/{k}": v / max(count, 1) for k, v in sums.items()})
        stop = options.max_steps is not None and step - steps_at_start >= options.max_steps
        if rank == 0:
            is_last_epoch = epoch + 1 == tc.epochs or stop
            if val_set is not None and ((epoch + 1) % options.val_every == 0 or is_last_epoch):
                result = validate(model, val_set, config, dim_stats, device, limit=options.val_frames,
                                  progress=options.progress, precision=precision)
                row.update(_val_row(result))
                metric = _metric(result)
                if metric > best:
                    best = metric
                    save_checkpoint(out / "best.pt", model, config, dim_stats,
                                    {"epoch": epoch, "best": best, "metric": list(BEST_METRIC), **camera_record})
            history.append(row)
            extra = {"epoch": epoch, "history": history, "best": best,
                     "optimizer": optimizer.state_dict(), **camera_record}
            save_checkpoint(out / "last.pt", model, config, dim_stats, extra)
            _write_csv(history, out / "log.csv")
            _plot(history, out / "curves.png")
            log.info("epoch %d: %s", epoch + 1, ", ".join(f"{k}={v:.4g}" for k, v in row.items() if k != "epoch"))
        last = row
        if stop:
            break
    if rank == 0 and val_set is not None and options.calibrate and history:
        _calibrate_outputs(model, val_set, config, dim_stats, device, precision, out, options)
    dump = os.environ.get("RTM3D_DUMP_WEIGHTS")
    if dump:  # for the DDP test: every rank's final learnable weights, to check they agree
        # (BatchNorm running statistics stay per rank, as in plain DDP; rank 0's are saved.)
        torch.save({k: v.detach().cpu() for k, v in model.named_parameters()}, dump.format(rank=rank))
    if distributed:
        dist.barrier()
        dist.destroy_process_group()
    return last
