"""Training of the group/person detector: CenterNet-style losses on the rendered RGB-D frames.

    result = train_detector(DetectorTrainConfig(data=Path("runs/detector_data")), out=Path("checkpoints/detector"))

Losses (per batch, the head contract of edge.perception.detector_config):
- heatmaps: the penalty-reduced focal loss of CenterNet (alpha 2, beta 4) over both class maps,
  divided by the number of box centres;
- offset and log-size: L1 at the centre cells of each class (reg_mask), divided by their number.
The net trains with batch norm (`DetectorNet(config, batch_norm=True)`); the checkpoint is the
BN-folded plain net (conv + bias, what the runtime runs).

Augmentation (honest: the labels move with the image): horizontal flip of image, depth and boxes
(p = 0.5), and colour jitter on RGB only (brightness, contrast, saturation, per-channel gain, and a
random channel permutation with p = 0.2).

Seeded (torch, NumPy, the batch order); AdamW with a linear warm-up and cosine decay over the
planned steps. After every epoch the validation frames are decoded and scored (AP@0.5 per class,
training.detector.evaluate); the epoch with the best mean of group and person AP is kept and training
stops after `patience` epochs without a better one. Files in `out`: detector.pt (state dict, load
with weights_only=True), detector.json (DetectorConfig, training config, validation scores, dataset
manifest checksum), detector_bn.pt (the unfolded batch-norm state, to continue training from),
detector_log.json and detector_loss.png.
"""

from __future__ import annotations

import hashlib
import json
import math
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch
from torch.nn import functional as F
from tqdm import tqdm

from edge.paths import REPO_ROOT, RUNS_DIR
from edge.perception.detector_config import CLASSES, HEATMAP, DetectorConfig
from firmware_bridge.config import FrozenConfig, require_positive
from firmware_bridge.errors import ConfigError
from training.detector.data import DetectorFrames
from training.detector.evaluate import EvalConfig, evaluate_detections, torch_detections
from training.detector.targets import batch_targets, flip_boxes
from training.models.detector import (
    CHECKPOINT_DIR,
    DetectorNet,
    fold_batch_norm,
    preprocess_torch,
)

ROOT = REPO_ROOT
DATA_DIR = RUNS_DIR / "detector_data"
FOCAL_ALPHA = 2.0
FOCAL_BETA = 4.0
HEATMAP_PRIOR_LOGIT = -2.19  # log(0.1 / 0.9)


@dataclass(frozen=True)
class DetectorTrainConfig(FrozenConfig):
    data: str = str(DATA_DIR)
    in_channels: int = 3  # 3: RGB, 4: RGB-D
    epochs: int = 30
    patience: int = 6
    max_steps: int = 0  # > 0: stop after this many optimiser steps (and plan the schedule over them)
    batch_size: int = 16
    lr: float = 2e-3
    weight_decay: float = 1e-4
    warmup_steps: int = 100
    size_weight: float = 1.0
    offset_weight: float = 1.0
    focal_per_class: bool = False  # normalise the heatmap loss per class (see focal_loss)
    flip: bool = True
    colour_jitter: bool = True
    max_train_frames: int = 0  # > 0: only the first frames (tests)
    max_val_frames: int = 0
    max_minutes: float = 0.0  # > 0: also stop (after the epoch in progress is cut short) past this wall time
    init_from: str = ""  # a detector.pt to start from (continue a short run)
    seed: int = 0
    threads: int = 1

    def __post_init__(self) -> None:
        require_positive("DetectorTrainConfig", epochs=self.epochs, batch_size=self.batch_size, lr=self.lr)
        if self.in_channels not in (3, 4):
            raise ConfigError(f"DetectorTrainConfig.in_channels must be 3 (RGB) or 4 (RGB-D), got {self.in_channels}")
        for name in ("patience", "max_steps", "warmup_steps", "max_train_frames", "max_val_frames", "max_minutes"):
            if getattr(self, name) < 0:
                raise ConfigError(f"DetectorTrainConfig.{name} must be >= 0, got {getattr(self, name)}")
        if self.threads < 1:
            raise ConfigError(f"DetectorTrainConfig.threads must be >= 1, got {self.threads}")


# ---- losses ----------------------------------------------------------------------------------------
def focal_loss(logits: torch.Tensor, target: torch.Tensor, per_class: bool = False) -> torch.Tensor:
    """CenterNet's penalty-reduced focal loss; logits and target (B, C, Hg, Wg).

    Sum / number of peaks; with per_class, each class map is divided by its own number of peaks and the
    classes are averaged (groups are ~4x rarer than persons: they would otherwise weigh ~4x less).
    """
    pos = target >= 1.0
    log_p = F.logsigmoid(logits)
    log_1mp = F.logsigmoid(-logits)
    p = torch.sigmoid(logits)
    pos_loss = -((1.0 - p) ** FOCAL_ALPHA) * log_p
    neg_loss = -((1.0 - target) ** FOCAL_BETA) * (p**FOCAL_ALPHA) * log_1mp
    loss = torch.where(pos, pos_loss, neg_loss)
    if per_class:
        per = loss.sum(dim=(0, 2, 3)) / pos.sum(dim=(0, 2, 3)).clamp(min=1)  # (C,)
        return per.mean() * 2.0  # x2: the same scale as the pooled form when classes are balanced
    return loss.sum() / pos.sum().clamp(min=1)


def head_losses(
    head: torch.Tensor, heatmap: torch.Tensor, reg: torch.Tensor, reg_mask: torch.Tensor, per_class: bool = False
) -> dict:
    """Loss terms of a batch: head (B, 10, Hg, Wg); heatmap (B, 2, ..), reg (B, 8, ..), reg_mask (B, 2, ..) bool."""
    hm = focal_loss(head[:, HEATMAP], heatmap, per_class)
    pred = head[:, HEATMAP.stop :]  # (B, 8, Hg, Wg) offsets and log sizes
    # reg rows: person offset (0, 1), group offset (2, 3), person size (4, 5), group size (6, 7)
    off_mask = reg_mask.repeat_interleave(2, dim=1)  # (B, 4, ..) person, person, group, group
    n = reg_mask.sum().clamp(min=1)
    err = (pred - reg).abs()
    off = (err[:, 0:4] * off_mask).sum() / n
    size = (err[:, 4:8] * off_mask).sum() / n
    return {"heatmap": hm, "offset": off, "size": size}


# ---- augmentation ----------------------------------------------------------------------------------
def colour_jitter(x: torch.Tensor, gen: torch.Generator) -> torch.Tensor:
    """Random brightness, contrast, saturation, channel gains and (p 0.2) channel order of RGB in [0, 1]."""
    b = x.shape[0]

    def uniform(lo: float, hi: float, *shape: int) -> torch.Tensor:
        return lo + (hi - lo) * torch.rand(b, *shape, generator=gen)

    rgb = x[:, :3]
    rgb = rgb * uniform(0.6, 1.4, 1, 1, 1) * uniform(0.85, 1.15, 3, 1, 1)
    mean = rgb.mean(dim=(1, 2, 3), keepdim=True)
    rgb = (rgb - mean) * uniform(0.7, 1.3, 1, 1, 1) + mean
    grey = rgb.mean(dim=1, keepdim=True)
    rgb = (rgb - grey) * uniform(0.5, 1.5, 1, 1, 1) + grey
    perm = torch.rand(b, generator=gen) < 0.2
    if bool(perm.any()):
        order = torch.stack([torch.randperm(3, generator=gen) for _ in range(b)])  # (B, 3)
        shuffled = torch.gather(rgb, 1, order[:, :, None, None].expand_as(rgb))
        rgb = torch.where(perm[:, None, None, None], shuffled, rgb)
    return torch.cat([rgb.clamp(0.0, 1.0), x[:, 3:]], dim=1)


def make_batch(frames: DetectorFrames, idx: np.ndarray, config: DetectorConfig, flip: np.ndarray) -> tuple:
    """Input (B, C, H, W) and targets of frames idx, each mirrored where flip is True."""
    rgb = frames.rgb[idx].copy()  # (B, H, W, 3)
    depth = np.stack([frames.depth_m(int(i)) for i in idx]) if config.in_channels == 4 else None  # (B, H, W)
    boxes, classes = [], []
    for k, i in enumerate(idx.tolist()):
        b = frames.boxes[i]
        if flip[k]:
            rgb[k] = rgb[k, :, ::-1]
            if depth is not None:
                depth[k] = depth[k, :, ::-1]
            b = flip_boxes(b, config.width_px)
        boxes.append(b)
        classes.append(frames.classes[i])
    x = preprocess_torch(torch.from_numpy(rgb), None if depth is None else torch.from_numpy(depth), config)
    t = batch_targets(boxes, classes, config)
    return x, torch.from_numpy(t.heatmap), torch.from_numpy(t.reg), torch.from_numpy(t.reg_mask)


# ---- training --------------------------------------------------------------------------------------
def _lr_factor(step: int, total: int, warmup: int) -> float:
    if warmup and step < warmup:
        return (step + 1) / warmup
    frac = min(1.0, (step - warmup) / max(total - warmup, 1))
    return 0.05 + 0.95 * 0.5 * (1.0 + math.cos(math.pi * frac))


def validate(net: DetectorNet, val: DetectorFrames) -> dict:
    folded = fold_batch_norm(net) if net.batch_norm else net
    ap = evaluate_detections(torch_detections(folded, val, EvalConfig()), val)
    return {"person_ap50": ap["person"]["ap"], "group_ap50": ap["group"]["ap"]}


def manifest_sha256(data: Path) -> str:
    return hashlib.sha256((Path(data) / "manifest.json").read_bytes()).hexdigest()


def _initial_net(cfg: DetectorTrainConfig, det_cfg: DetectorConfig) -> DetectorNet:
    """The batch-norm training net, channels-last: from `init_from`'s state or fresh with the heatmap prior."""
    net = DetectorNet(det_cfg, batch_norm=True)
    if cfg.init_from:
        start = torch.load(cfg.init_from, weights_only=True)
        if not any(".bn." in k for k in start):
            raise ConfigError(
                f"init_from {cfg.init_from}: needs the batch-norm training state (detector_bn.pt), not a folded net"
            )
        net.load_state_dict(start)
    else:
        with torch.no_grad():  # heatmap prior 0.1 (CenterNet): the focal loss starts small, not ~50
            net.out.bias[HEATMAP] = HEATMAP_PRIOR_LOGIT
    return net.to(memory_format=torch.channels_last)  # ~1.5x faster convs on CPU than NCHW (measured here)


def _out_of_time(cfg: DetectorTrainConfig, step: int, total: int, t0: float) -> bool:
    """The planned steps are done or the wall-time budget (`max_minutes`) is spent."""
    return bool(step >= total or (cfg.max_minutes and time.perf_counter() - t0 > 60.0 * cfg.max_minutes))


@dataclass
class _Run:
    """What one training run carries between epochs: data, net, optimiser, random streams, progress."""

    cfg: DetectorTrainConfig
    det_cfg: DetectorConfig
    train_set: DetectorFrames
    net: DetectorNet
    opt: torch.optim.Optimizer
    rng: np.random.Generator
    gen: torch.Generator
    steps_per_epoch: int
    total: int
    t0: float
    bar: object = None
    step: int = 0
    best: float = -1.0


def _train_epoch(run: _Run) -> tuple[dict, int]:
    """One pass over the shuffled training frames (cut short by the step or time budget): the summed
    loss terms and the number of batches."""
    cfg, net, opt, rng = run.cfg, run.net, run.opt, run.rng
    net.train()
    order = rng.permutation(len(run.train_set))
    sums = {"loss": 0.0, "heatmap": 0.0, "offset": 0.0, "size": 0.0}
    n_batches = 0
    for lo in range(0, run.steps_per_epoch * cfg.batch_size, cfg.batch_size):
        if _out_of_time(cfg, run.step, run.total, run.t0):
            break
        idx = order[lo : lo + cfg.batch_size]
        flip = rng.uniform(size=idx.size) < 0.5 if cfg.flip else np.zeros(idx.size, bool)
        x, hm, reg, mask = make_batch(run.train_set, idx, run.det_cfg, flip)
        if cfg.colour_jitter:
            x = colour_jitter(x, run.gen)
        x = x.contiguous(memory_format=torch.channels_last)
        for group in opt.param_groups:
            group["lr"] = cfg.lr * _lr_factor(run.step, run.total, cfg.warmup_steps)
        terms = head_losses(net(x), hm, reg, mask, cfg.focal_per_class)
        loss = terms["heatmap"] + cfg.offset_weight * terms["offset"] + cfg.size_weight * terms["size"]
        if not torch.isfinite(loss):
            raise FloatingPointError(f"detector training: loss is {loss.item()} at step {run.step}")
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        run.step += 1
        n_batches += 1
        sums["loss"] += loss.item()
        for k in ("heatmap", "offset", "size"):
            sums[k] += terms[k].item()
        if run.bar is not None:
            run.bar.update(1)
            run.bar.set_postfix(loss=f"{loss.item():.3f}", best=f"{run.best:.3f}")
    return sums, n_batches


def _log_epoch(log: dict, run: _Run, epoch: int, sums: dict, n_batches: int, scores: dict) -> None:
    """Append one epoch's mean losses and validation APs to the log (and print them with the progress bar)."""
    log["epoch"].append(epoch)
    log["step"].append(run.step)
    log["train_loss"].append(sums["loss"] / n_batches)
    for k in ("heatmap", "offset", "size"):
        log[k].append(sums[k] / n_batches)
    log["val_person_ap50"].append(scores["person_ap50"])
    log["val_group_ap50"].append(scores["group_ap50"])
    log["seconds"].append(round(time.perf_counter() - run.t0, 1))
    if run.bar is not None:
        run.bar.write(
            f"epoch {epoch}: loss {log['train_loss'][-1]:.3f} val person AP {scores['person_ap50']:.3f} "
            f"group AP {scores['group_ap50']:.3f}"
        )


def _write_outputs(
    run: _Run, out: Path, best_state: dict, best_epoch: int, best_scores: dict, val_set: DetectorFrames, log: dict
) -> dict:
    """Save the best epoch (folded and batch-norm states), detector.json, the log and its plot; the summary."""
    cfg = run.cfg
    run.net.load_state_dict(best_state)
    folded = fold_batch_norm(run.net)
    torch.save(folded.state_dict(), out / "detector.pt")
    torch.save(best_state, out / "detector_bn.pt")  # with batch norm: what init_from continues from
    summary = {
        "detector": run.det_cfg.to_dict(),
        "train": {**_config_dict(cfg), "data": _portable(cfg.data), "init_from": _portable(cfg.init_from)},
        "best_epoch": best_epoch,
        "val": best_scores,
        "steps": run.step,
        "seconds": round(time.perf_counter() - run.t0, 1),
        "train_frames": len(run.train_set),
        "val_frames": len(val_set),
        "data_manifest_sha256": manifest_sha256(Path(cfg.data)),
        "classes": list(CLASSES),
    }
    (out / "detector.json").write_text(json.dumps(summary, indent=2) + "\n")
    (out / "detector_log.json").write_text(json.dumps(log, indent=2) + "\n")
    plot_log(log, out / "detector_loss.png")
    return summary


def train_detector(
    cfg: DetectorTrainConfig, out: Path = CHECKPOINT_DIR, progress: bool = True, detector: DetectorConfig | None = None
) -> dict:
    """Train, keep the best validation epoch in `out`; returns the summary written to detector.json."""
    torch.set_num_threads(cfg.threads)
    torch.manual_seed(cfg.seed)
    rng = np.random.default_rng(cfg.seed)
    gen = torch.Generator().manual_seed(cfg.seed)
    det_cfg = detector or DetectorConfig(in_channels=cfg.in_channels)
    if det_cfg.in_channels != cfg.in_channels:
        raise ConfigError(f"detector in_channels {det_cfg.in_channels} != training in_channels {cfg.in_channels}")
    train_set = DetectorFrames.load(Path(cfg.data), "train", cfg.max_train_frames)
    val_set = DetectorFrames.load(Path(cfg.data), "val", cfg.max_val_frames)
    net = _initial_net(cfg, det_cfg)
    opt = torch.optim.AdamW(net.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    steps_per_epoch = max(1, len(train_set) // cfg.batch_size)
    total = cfg.max_steps or cfg.epochs * steps_per_epoch
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    log: dict = {k: [] for k in ("epoch", "step", "train_loss", "heatmap", "offset", "size", "val_person_ap50",
                                 "val_group_ap50", "seconds")}
    run = _Run(cfg, det_cfg, train_set, net, opt, rng, gen, steps_per_epoch, total, time.perf_counter())
    best_epoch, stale = -1, 0
    best_state = None
    if progress:
        run.bar = tqdm(total=min(total, cfg.epochs * steps_per_epoch), desc=f"detector C={cfg.in_channels}",
                       unit="step")
    for epoch in range(cfg.epochs):
        sums, n_batches = _train_epoch(run)
        if n_batches == 0:
            break
        scores = validate(net, val_set)
        score = float(np.nanmean([scores["person_ap50"], scores["group_ap50"]]))
        _log_epoch(log, run, epoch, sums, n_batches, scores)
        if score > run.best:
            run.best, best_epoch, stale = score, epoch, 0
            best_state = {k: v.detach().clone() for k, v in net.state_dict().items()}
            best_scores = scores
        else:
            stale += 1
            if cfg.patience and stale >= cfg.patience:
                break
        if _out_of_time(cfg, run.step, total, run.t0):
            break
    if run.bar is not None:
        run.bar.close()
    if best_state is None:
        raise RuntimeError("detector training: no epoch finished (no training frames?)")
    return _write_outputs(run, out, best_state, best_epoch, best_scores, val_set, log)


def _portable(path: str) -> str:
    """A path relative to the repository when it is inside it (no host paths in committed JSON)."""
    if not path:
        return path
    try:
        return str(Path(path).resolve().relative_to(ROOT))
    except ValueError:
        return path


def _config_dict(cfg) -> dict:
    return {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(cfg).items()}



def plot_log(log: dict, path: Path) -> None:
    import matplotlib  # optional heavy dep (the train extra)

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # optional heavy dep (the train extra)

    fig, (a, b) = plt.subplots(1, 2, figsize=(9, 3.5))
    a.plot(log["epoch"], log["train_loss"], label="total")
    for k in ("heatmap", "offset", "size"):
        a.plot(log["epoch"], log[k], label=k, lw=0.8)
    a.set_xlabel("epoch")
    a.set_ylabel("training loss")
    a.set_yscale("log")
    a.legend()
    b.plot(log["epoch"], log["val_person_ap50"], label="person")
    b.plot(log["epoch"], log["val_group_ap50"], label="group")
    b.set_xlabel("epoch")
    b.set_ylabel("validation AP@0.5")
    b.set_ylim(0, 1)
    b.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=80)
    plt.close(fig)
