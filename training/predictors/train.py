"""Training of the learned predictors: NLL of a bivariate Gaussian, leave-one-out splits.

Seeded and reproducible on one thread: the same command gives the same
checkpoint. Validation ADE (deterministic, the mean) picks the best epoch and
stops training early. Checkpoints are plain state dicts (loaded with
`weights_only=True`) with a JSON config beside them; a JSON log and PNG plot of
the loss curves go next to them.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import os
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
import torch.distributed as dist
from torch.nn.parallel import DistributedDataParallel
from tqdm import tqdm

from edge.paths import CHECKPOINTS_DIR
from edge.replay.ethucy import TrackTable, load_split_tables, split_files
from training.data.agents import Agents, build_agents
from training.data.protocols import WindowSet, get_protocol, sample_windows
from training.models import BackboneConfig, build_model
from training.models.backbone import bivariate_nll

CHECKPOINTS = CHECKPOINTS_DIR
# SG-LSTM: members of a *detected* group form one entity only when their velocities at the last observed
# step differ by at most this (annotated groups link by distance alone). Chosen per protocol on validation
# ADE over three seeds (README, "SG-LSTM entities"): standard prefers the loose rule, paper the strict one.
SG_LINK_DV_MPS = {"standard": 0.5, "paper": 0.15}
# After training, the mean residual over constant velocity is multiplied by the one of these with the best
# validation ADE (`calibrate_residual`, folded into the head weights).
RESIDUAL_SCALES = (0.0, 0.25, 0.5, 0.75, 1.0)


@dataclass(frozen=True)
class TrainConfig:
    model: str = "sg-lstm"
    split: str = "eth"
    protocol: str = "standard"
    epochs: int = 15
    patience: int = 5
    lr: float = 2e-3
    lr_decay: float = 0.9  # per epoch
    batch_agents: int = 1024
    weight_decay: float = 0.0
    flip_aug: bool = True
    speed_aug: tuple[float, float] = (1.0, 1.0)  # uniform range of a per-batch scale of the whole scene
    seed: int = 0
    max_steps: int = 0  # > 0: stop after this many optimiser steps (tests)
    train_min_peds: int = 1  # every training window, single pedestrians included
    loss: str = "nll+ade"  # "nll": bivariate-Gaussian NLL; "nll+ade": NLL plus ade_weight * ADE of the mean
    ade_weight: float = 1.0
    group_link_dv_mps: float | None = None  # None: SG_LINK_DV_MPS of the protocol
    backbone: BackboneConfig = field(default_factory=BackboneConfig)

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        if d["group_link_dv_mps"] is None:  # the protocol's rule: left out, so configs written before the
            del d["group_link_dv_mps"]      # field existed are reproduced byte for byte
        d["backbone"] = self.backbone.to_dict()
        d["speed_aug"] = list(self.speed_aug)
        return d

    @classmethod
    def from_dict(cls, d: dict) -> TrainConfig:
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = set(d) - known
        if unknown:
            raise ValueError(f"unknown training config keys: {', '.join(sorted(unknown))}")
        d = dict(d)
        if "backbone" in d:
            d["backbone"] = BackboneConfig.from_dict(d["backbone"])
        if "speed_aug" in d:
            d["speed_aug"] = tuple(d["speed_aug"])
        return cls(**d)


class WindowBatches:
    """Agents and samples of a WindowSet, batched by whole windows."""

    def __init__(self, ws: WindowSet, agents: Agents):
        self.ws = ws
        self.agents = agents
        n_w = ws.n_windows
        a_counts = np.bincount(agents.scene, minlength=n_w)
        self.a_start = np.concatenate([[0], np.cumsum(a_counts)])
        self.s_start = ws.window_start
        self.obs_agent = torch.tensor(agents.obs_m, dtype=torch.float32)
        self.obs_sample_last = torch.tensor(ws.obs_m[:, -1], dtype=torch.float32)
        self.fut = torch.tensor(ws.fut_m, dtype=torch.float32)
        self.offset = torch.tensor(agents.sample_offset_m, dtype=torch.float32)

    def plan(self, order: np.ndarray, max_agents: int) -> list[list[int]]:
        """Windows in `order`, cut into batches of at most `max_agents` agents (one window may exceed it)."""
        plan, batch, n = [], [], 0
        for w in order:
            size = int(self.a_start[w + 1] - self.a_start[w])
            if batch and n + size > max_agents:
                plan.append(batch)
                batch, n = [], 0
            batch.append(int(w))
            n += size
        if batch:
            plan.append(batch)
        return plan

    def batches(self, order: np.ndarray, max_agents: int):
        for windows in self.plan(order, max_agents):
            yield self.gather(windows)

    def gather(self, windows: list[int]):
        a_idx = np.concatenate([np.arange(self.a_start[w], self.a_start[w + 1]) for w in windows])
        s_idx = np.concatenate([np.arange(self.s_start[w], self.s_start[w + 1]) for w in windows])
        remap = np.full(self.agents.obs_m.shape[0], -1, np.int64)
        remap[a_idx] = np.arange(a_idx.size)
        a_t, s_t = torch.from_numpy(a_idx), torch.from_numpy(s_idx)
        return {
            "obs": self.obs_agent[a_t],
            "scene": torch.from_numpy(self.agents.scene[a_idx]),
            "sample_agent": torch.from_numpy(remap[self.agents.sample_agent[s_idx]]),
            "last": self.obs_sample_last[s_t],
            "fut": self.fut[s_t],
            "offset": self.offset[s_t],
        }


def augment(batch: dict, rng: np.random.Generator, cfg: TrainConfig) -> dict:
    flip = cfg.flip_aug and rng.random() < 0.5
    lo, hi = cfg.speed_aug
    scale = float(rng.uniform(lo, hi)) if hi > lo else 1.0
    if not flip and scale == 1.0:
        return batch
    m = torch.tensor([scale, -scale if flip else scale])
    return {k: (v * m if k in ("obs", "last", "fut", "offset") else v) for k, v in batch.items()}


def batch_loss(model, batch: dict, pred_len: int) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Mean NLL over every sample and step, mean ADE (metres), and the batch's summed ADE."""
    out = model(batch["obs"], batch["scene"], pred_len)
    sa = batch["sample_agent"]
    rot = out["rot"][sa]  # (S, 2, 2)
    target = torch.einsum("sab,stb->sta", rot, batch["fut"] - batch["last"][:, None, :])
    nll = bivariate_nll(target, out["mu"][sa], out["sigma"][sa], out["rho"][sa])
    pred = out["pred"][sa] + batch["offset"][:, None, :]
    ade = (pred - batch["fut"]).norm(dim=-1).mean(dim=1)
    return nll.mean(), ade.mean(), ade.sum().detach()


def validate(model, val_b: WindowBatches, pred_len: int) -> tuple[float, float]:
    """Mean NLL and mean ADE (metres) over every validation sample, in eval mode without gradients."""
    model.eval()
    v_nll, v_ade, n = 0.0, 0.0, 0
    with torch.no_grad():
        for batch in val_b.batches(np.arange(val_b.ws.n_windows), 4096):
            nll, _, ade_sum = batch_loss(model, batch, pred_len)
            k = batch["fut"].shape[0]
            v_nll += float(nll) * k
            v_ade += float(ade_sum)
            n += k
    return v_nll / max(n, 1), v_ade / max(n, 1)


def scale_residual(model, scale: float) -> None:
    """Multiply the direct head's mean residual (dmu_x, dmu_y of every future step) by `scale`, in place."""
    if model.config.decoder != "direct":
        raise ValueError("the residual scale applies to the direct decoder only")
    rows = torch.arange(model.config.pred_len * 5).view(-1, 5)[:, :2].reshape(-1)
    with torch.no_grad():
        model.head.weight[rows] *= scale
        model.head.bias[rows] *= scale


def calibrate_residual(model, val_b: WindowBatches, pred_len: int) -> dict:
    """Shrink the learned residual over constant velocity by the factor of RESIDUAL_SCALES with the best
    validation ADE, folded into the head's weights (the edge runtime needs nothing new). The epoch was chosen
    at scale 1; validation then prefers a smaller one on every split (README). Rollout models are left as is.
    Returns {"scale": chosen, "val_ade": {scale: ADE}}."""
    if model.config.decoder != "direct":
        return {"scale": 1.0, "val_ade": {}}
    head = {k: v.clone() for k, v in model.head.state_dict().items()}  # only the head changes with the scale
    ades = {}
    for scale in RESIDUAL_SCALES:
        model.head.load_state_dict(head)
        scale_residual(model, scale)
        ades[scale] = validate(model, val_b, pred_len)[1]
    chosen = min(RESIDUAL_SCALES, key=lambda k: (ades[k], -k))  # ties: the larger scale (less shrinkage)
    model.head.load_state_dict(head)
    if chosen != 1.0:
        scale_residual(model, chosen)
    return {"scale": chosen, "val_ade": {str(k): v for k, v in ades.items()}}


def predict_windows(model, ws: WindowSet, model_name: str, max_agents: int = 4096) -> np.ndarray:
    """Deterministic prediction (mean) for every sample: (n_samples, pred_len, 2)."""
    wb = WindowBatches(ws, build_agents(model_name, ws, model.config))
    out = np.zeros_like(ws.fut_m)
    model.eval()
    with torch.no_grad():
        for w_idx, batch in _indexed_batches(wb, max_agents):
            res = model(batch["obs"], batch["scene"], ws.protocol.pred_len)
            pred = res["pred"][batch["sample_agent"]] + batch["offset"][:, None, :]
            out[w_idx] = pred.double().numpy()
    return out


def _indexed_batches(wb: WindowBatches, max_agents: int):
    order = np.arange(wb.ws.n_windows)
    start = 0
    for batch in wb.batches(order, max_agents):
        n_s = batch["fut"].shape[0]
        yield np.arange(start, start + n_s), batch
        start += n_s


def data_sha256(split: str, part: str = "train") -> str:
    h = hashlib.sha256()
    for path in split_files(split, part) + split_files(split, "val"):
        h.update(path.name.encode())
        h.update(path.read_bytes())
    return h.hexdigest()


def tables_sha256(tables: dict[str, list[TrackTable]]) -> str:
    """Digest of in-memory tables by part (name, step, shapes and contents of frames, ids, positions, and
    the groups), for checkpoints trained on `tables`: moving a table between parts changes it."""
    h = hashlib.sha256()
    for part in sorted(tables):
        h.update(f"part {part} {len(tables[part])}\n".encode())
        for t in tables[part]:
            h.update(f"table {t.name} dt {t.dt_s!r}\n".encode())
            for a in (t.frames, t.ped_ids, t.positions_m):
                h.update(f"{a.dtype} {a.shape}\n".encode())
                h.update(np.ascontiguousarray(a).tobytes())
            h.update(repr(sorted(sorted(int(i) for i in g) for g in t.groups)).encode())
    return h.hexdigest()


def checkpoint_paths(model: str, split: str, protocol: str, root: Path = CHECKPOINTS) -> dict[str, Path]:
    base = root / protocol / f"{model}_{split}"
    return {"weights": base.with_suffix(".pt"), "config": base.with_suffix(".json"),
            "log": root / protocol / "logs" / f"{model}_{split}.json",
            "plot": root / protocol / "logs" / f"{model}_{split}.png"}


def _distributed() -> tuple[int, int]:
    """(rank, world size); joins the gloo process group when started by torchrun."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world <= 1:
        return 0, 1

    if not dist.is_initialized():
        dist.init_process_group("gloo")
    return dist.get_rank(), world


def check_link_dv(dv_mps: float) -> float:
    """A velocity-rule value, refused unless it is a finite speed > 0 m/s."""
    if not (math.isfinite(dv_mps) and dv_mps > 0):
        raise ValueError(f"group_link_dv_mps must be a finite speed > 0 m/s, got {dv_mps}")
    return float(dv_mps)


def link_dv_mps(cfg: TrainConfig) -> float:
    """The backbone's group_link_dv_mps for this run: TrainConfig's when set (sg-lstm only), else the
    protocol's validated rule for sg-lstm, else the backbone default (the other models form no entities)."""
    if cfg.backbone.group_link_dv_mps != BackboneConfig().group_link_dv_mps:
        raise ValueError("set TrainConfig.group_link_dv_mps (sgnav train --link-dv), not "
                         "backbone.group_link_dv_mps: training sets the backbone's value from it")
    if cfg.model != "sg-lstm":
        if cfg.group_link_dv_mps is not None:
            raise ValueError(f"group_link_dv_mps applies to sg-lstm only, not {cfg.model}")
        return cfg.backbone.group_link_dv_mps
    if cfg.group_link_dv_mps is None:
        return SG_LINK_DV_MPS.get(cfg.protocol, cfg.backbone.group_link_dv_mps)
    return check_link_dv(cfg.group_link_dv_mps)


def _window_batches(cfg: TrainConfig, tables: dict[str, list[TrackTable]] | None
                    ) -> tuple[WindowBatches, WindowBatches, BackboneConfig]:
    """Training and validation windows (the split's files, or `tables`) with their agents, batched;
    and the backbone config this run builds (protocol horizon, group link rule)."""
    proto = get_protocol(cfg.protocol)
    if tables is not None and set(tables) != {"train", "val"}:
        raise ValueError(f"tables must have exactly the keys 'train' and 'val', got {sorted(tables)}")
    train_tables = tables["train"] if tables else load_split_tables(cfg.split, "train")
    val_tables = tables["val"] if tables else load_split_tables(cfg.split, "val")
    train_ws = sample_windows(train_tables, proto, min_peds=cfg.train_min_peds)
    val_ws = sample_windows(val_tables, proto)
    backbone = cfg.backbone.replace(pred_len=proto.pred_len, group_link_dv_mps=link_dv_mps(cfg))
    train_b = WindowBatches(train_ws, build_agents(cfg.model, train_ws, backbone))
    val_b = WindowBatches(val_ws, build_agents(cfg.model, val_ws, backbone))
    return train_b, val_b, backbone


def _train_epoch(cfg: TrainConfig, model, net, opt, train_b: WindowBatches, rng: np.random.Generator, epoch: int,
                 rank: int, world: int, log: dict, steps: int) -> tuple[list[float], int]:
    """One epoch of optimiser steps on this rank's share of the seeded batch plan (stopping at max_steps):
    the batch losses and the step count after it. Each step's loss is also appended to log["step_losses"]."""
    pred_len = get_protocol(cfg.protocol).pred_len
    model.train()
    losses = []
    plan = train_b.plan(rng.permutation(train_b.ws.n_windows), cfg.batch_agents)
    plan = plan[: len(plan) // world * world]  # equal batch counts per rank
    aug_rng = np.random.default_rng([cfg.seed, epoch, rank])
    for windows in plan[rank::world]:
        batch = augment(train_b.gather(windows), aug_rng, cfg)
        nll, ade, _ = batch_loss(net, batch, pred_len)
        loss = nll if cfg.loss == "nll" else nll + cfg.ade_weight * ade
        opt.zero_grad()
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), 5.0)
        opt.step()
        losses.append(float(loss.detach()))
        log["step_losses"].append(losses[-1])
        steps += 1
        if cfg.max_steps and steps >= cfg.max_steps:
            break
    return losses, steps


def _save_checkpoint(cfg: TrainConfig, model, best: dict, val_b: WindowBatches, log: dict, paths: dict[str, Path],
                     tables: dict[str, list[TrackTable]] | None, result: dict) -> dict:
    """Rank 0: the best epoch's weights, residual-calibrated on validation, with its config JSON, the log
    and its plot; the calibration is added to the log and its scale to result, which is returned."""
    if best["state"] is None:
        raise RuntimeError(f"{cfg.model} {cfg.split} {cfg.protocol}: no epoch gave a finite validation ADE "
                           "(diverged?); nothing to save")
    proto = get_protocol(cfg.protocol)
    model.load_state_dict(best["state"])
    calibration = calibrate_residual(model, val_b, proto.pred_len)
    log["residual_calibration"] = calibration
    result["residual_scale"] = calibration["scale"]
    paths["log"].parent.mkdir(parents=True, exist_ok=True)
    torch.save(model.state_dict(), paths["weights"])
    # "train" is the config as given (group_link_dv_mps None = the protocol's); "backbone" is what ran
    meta = {"model": cfg.model, "split": cfg.split, "protocol": cfg.protocol,
            "obs_len": proto.obs_len, "pred_len": proto.pred_len, "backbone": model.config.to_dict(),
            "train": cfg.to_dict(), "best_epoch": best["epoch"], "best_val_ade": best["val_ade"],
            "residual_calibration": calibration,
            "train_data_sha256": data_sha256(cfg.split) if tables is None else tables_sha256(tables)}
    paths["config"].write_text(json.dumps(meta, indent=2) + "\n")
    paths["log"].write_text(json.dumps(log, indent=2) + "\n")
    plot_log(log, paths["plot"])
    return result


def train(cfg: TrainConfig, out_root: Path = CHECKPOINTS, progress: bool = True,
          tables: dict[str, list[TrackTable]] | None = None) -> dict:
    """Train one model on one split. Under torchrun (WORLD_SIZE > 1) every rank takes every
    world-th batch of the same seeded epoch plan and gradients are averaged (DDP, gloo);
    rank 0 alone writes the checkpoint.

    `tables` ({"train": [...], "val": [...]}) replaces the split's files, for studies (`sgnav ceiling`);
    the checkpoint's config then records the tables' digest instead of the split files'."""
    if cfg.loss not in ("nll", "nll+ade"):
        raise ValueError(f"loss must be 'nll' or 'nll+ade', got {cfg.loss!r}")
    rank, world = _distributed()
    progress = progress and rank == 0
    torch.manual_seed(cfg.seed)
    rng = np.random.default_rng(cfg.seed)
    proto = get_protocol(cfg.protocol)
    link_dv_mps(cfg)  # refuse a bad rule before loading any data
    train_b, val_b, backbone = _window_batches(cfg, tables)
    model = build_model(cfg.model, backbone)
    net = model
    if world > 1:
        net = DistributedDataParallel(model)
    opt = torch.optim.Adam(model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    sched = torch.optim.lr_scheduler.ExponentialLR(opt, gamma=cfg.lr_decay)
    log = {"config": cfg.to_dict(), "epochs": [], "train_samples": train_b.ws.n_samples,
           "val_samples": val_b.ws.n_samples, "step_losses": []}
    best = {"val_ade": float("inf"), "epoch": -1, "state": None}
    steps, bad_epochs = 0, 0
    bar = None
    if progress:
        bar = tqdm(total=cfg.epochs, desc=f"{cfg.model} {cfg.split} {cfg.protocol}", unit="epoch")
    t0 = time.perf_counter()
    for epoch in range(cfg.epochs):
        losses, steps = _train_epoch(cfg, model, net, opt, train_b, rng, epoch, rank, world, log, steps)
        sched.step()
        val_nll, val_ade = validate(model, val_b, proto.pred_len)
        entry = {"epoch": epoch, "train_nll": float(np.mean(losses)) if losses else float("nan"),
                 "val_nll": val_nll, "val_ade": val_ade, "steps": steps, "elapsed_s": time.perf_counter() - t0}
        log["epochs"].append(entry)
        if entry["val_ade"] < best["val_ade"] - 1e-5:
            best = {"val_ade": entry["val_ade"], "epoch": epoch,
                    "state": {k: v.detach().clone() for k, v in model.state_dict().items()}}
            bad_epochs = 0
        else:
            bad_epochs += 1
        if bar is not None:
            bar.set_postfix(train_nll=f"{entry['train_nll']:.3f}", val_ade=f"{entry['val_ade']:.3f}")
            bar.update(1)
        if bad_epochs >= cfg.patience or (cfg.max_steps and steps >= cfg.max_steps):
            break
    if bar is not None:
        bar.close()
    log["best_epoch"] = best["epoch"]
    log["best_val_ade"] = best["val_ade"]
    log["train_seconds"] = time.perf_counter() - t0
    log["world_size"] = world
    paths = checkpoint_paths(cfg.model, cfg.split, cfg.protocol, out_root)
    result = {"paths": {k: str(v) for k, v in paths.items()}, "best_val_ade": best["val_ade"],
              "best_epoch": best["epoch"], "seconds": log["train_seconds"], "rank": rank}
    if rank != 0:
        return result
    return _save_checkpoint(cfg, model, best, val_b, log, paths, tables, result)


class AlreadyCalibrated(ValueError):
    """`calibrate_existing` on a checkpoint whose residual scale is already folded in."""


def calibrate_existing(model: str, split: str, protocol: str, root: Path = CHECKPOINTS) -> dict:
    """`calibrate_residual` for a checkpoint trained before training did it: the same validation windows and
    agents as its training run, weights and config rewritten in place. Refuses (AlreadyCalibrated) one
    already calibrated, and one not trained on the split's own files."""
    paths = checkpoint_paths(model, split, protocol, root)
    net, meta = load_checkpoint(model, split, protocol, root)
    if "residual_calibration" in meta:
        raise AlreadyCalibrated(f"{paths['config']}: already calibrated (residual scale "
                         f"{meta['residual_calibration']['scale']}); retrain to calibrate again")
    if meta.get("train_data_sha256") != data_sha256(split):
        raise ValueError(f"{paths['config']}: not trained on the {split} split's files (train_data_sha256 "
                         "differs), so its validation windows are unknown; retrain it instead")
    proto = get_protocol(protocol)
    val_ws = sample_windows(load_split_tables(split, "val"), proto)
    calibration = calibrate_residual(net, WindowBatches(val_ws, build_agents(model, val_ws, net.config)),
                                     proto.pred_len)
    torch.save(net.state_dict(), paths["weights"])
    # the key where train() writes it, so both paths give the same layout
    meta = {**{k: v for k, v in meta.items() if k != "train_data_sha256"}, "residual_calibration": calibration,
            "train_data_sha256": meta["train_data_sha256"]}
    paths["config"].write_text(json.dumps(meta, indent=2) + "\n")
    if paths["log"].is_file():
        log = json.loads(paths["log"].read_text())
        log["residual_calibration"] = calibration
        paths["log"].write_text(json.dumps(log, indent=2) + "\n")
    return calibration


def plot_log(log: dict, path: Path) -> None:
    import matplotlib  # optional heavy dep (the train extra)

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # optional heavy dep (the train extra)

    ep = [e["epoch"] for e in log["epochs"]]
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(9, 3.5))
    a1.plot(ep, [e["train_nll"] for e in log["epochs"]], label="train NLL")
    a1.plot(ep, [e["val_nll"] for e in log["epochs"]], label="val NLL")
    a1.set_xlabel("epoch")
    a1.legend()
    a2.plot(ep, [e["val_ade"] for e in log["epochs"]], label="val ADE (m)", color="C2")
    a2.axvline(log.get("best_epoch", -1), color="grey", ls="--", lw=0.8)
    a2.set_xlabel("epoch")
    a2.legend()
    c = log["config"]
    fig.suptitle(f"{c['model']} {c['split']} {c['protocol']}")
    fig.tight_layout()
    fig.savefig(path, dpi=80)
    plt.close(fig)


def load_checkpoint(model: str, split: str, protocol: str, root: Path = CHECKPOINTS):
    paths = checkpoint_paths(model, split, protocol, root)
    if not paths["weights"].is_file():
        raise FileNotFoundError(
            f"no checkpoint {paths['weights']}; train it: sgnav train --model {model} --split {split} "
            f"--protocol {protocol}")
    meta = json.loads(paths["config"].read_text())
    net = build_model(model, BackboneConfig.from_dict(meta["backbone"]))
    net.load_state_dict(torch.load(paths["weights"], weights_only=True))
    net.eval()
    return net, meta
