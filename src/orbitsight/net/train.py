"""``orbitsight train``: the network trained from scratch on generated recordings.

CPU or CUDA (taken when present), several GPUs through ``torchrun`` (PyTorch
DDP: each rank draws a disjoint part of every epoch's permutation), checkpoints
every few hundred steps and at each epoch's end, exact resume after an
interruption, a validation score (mask and keypoint AP) each epoch, and
determinism for a seed: sample i of epoch e is augmented by a generator seeded
with (seed, e, i), and the epoch's order by (seed, e).
"""

from __future__ import annotations

import json
import math
import os
import sys
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from orbitsight.errors import OrbitsightError
from orbitsight.net.config import DecodeConfig, NetConfig
from orbitsight.net.data import AugmentConfig, CachedFrames, build_cache, make_sample


@dataclass
class TrainConfig:
    """What ``orbitsight train`` does; the CLI flags map one to one."""

    data: list[str] = field(default_factory=list)
    """Generated recordings (or folders of scene_* recordings) to train on."""
    out: str = "runs/net"
    """Run folder: cache/, last.pt, best.pt, log.jsonl."""
    val: str | None = None
    """A held-out generated recording for the per-epoch validation score."""
    val_frames: int = 40
    """Frames of ``val`` scored each epoch."""
    epochs: int = 12
    batch: int = 8
    """Images per step (per rank under DDP)."""
    lr: float = 3e-3
    """Peak AdamW learning rate (cosine decay after a linear warm-up)."""
    weight_decay: float = 5e-4
    warmup_steps: int = 300
    seed: int = 0
    workers: int = 0
    """DataLoader worker processes preparing samples (0: in the training process,
    best on a 2-core machine where a worker only competes with the trainer)."""
    ckpt_every: int = 200
    """Steps between checkpoints (and at every epoch's end)."""
    resume: bool = True
    """Continue from out/last.pt when it exists."""
    threads: int = 0
    """CPU threads for PyTorch (0: its default). On a shared machine 1 thread is
    steadier: a two-thread step waits for whichever thread was preempted."""
    max_steps: int | None = None
    """Stop after this many steps (smoke tests); the schedule still spans all epochs."""
    net: NetConfig = field(default_factory=NetConfig)
    augment: AugmentConfig = field(default_factory=AugmentConfig)


class _Samples:
    """torch Dataset over (epoch, index) pairs so augmentation is seeded per epoch."""

    def __init__(self, frames_dir: Path, net: NetConfig, aug: AugmentConfig, seed: int):
        self.dir, self.net, self.aug, self.seed = frames_dir, net, aug, seed
        self.frames: CachedFrames | None = None

    def __getitem__(self, key):
        if self.frames is None:  # opened lazily, once per worker process
            self.frames = CachedFrames(self.dir)
        epoch, index = key
        return make_sample(self.frames, index, self.net, self.aug, self.seed, epoch)


def _worker_init(_: int) -> None:
    # one thread per data worker: spinning BLAS/OpenCV pools starve the trainer on few cores
    import cv2
    import torch

    torch.set_num_threads(1)
    cv2.setNumThreads(1)


def _order(n: int, seed: int, epoch: int, rank: int, world: int) -> np.ndarray:
    perm = np.random.default_rng([seed, epoch, 7]).permutation(n)
    return perm[rank::world]


def _save(path: Path, state: dict) -> None:
    import torch

    tmp = path.with_name(path.name + ".partial")
    torch.save(state, tmp)
    tmp.replace(path)


def train(cfg: TrainConfig, progress: bool = True) -> Path:
    """Train; returns the path of the best checkpoint (or last when there is no val)."""
    import torch
    import torch.distributed as dist
    from torch.utils.data import DataLoader
    from tqdm import tqdm

    from orbitsight.net.loss import collate, yolact_kp_loss
    from orbitsight.net.model import YolactKP
    from orbitsight.net.runtime import TorchDetector
    from orbitsight.net.validate import score_detector

    if not cfg.data:
        raise OrbitsightError("train: give at least one recording with --data")
    world = int(os.environ.get("WORLD_SIZE", "1"))
    rank = int(os.environ.get("RANK", "0"))
    cuda = torch.cuda.is_available()
    if cfg.threads:
        torch.set_num_threads(cfg.threads)
    if world > 1:
        dist.init_process_group("nccl" if cuda else "gloo")
    device = torch.device(f"cuda:{int(os.environ.get('LOCAL_RANK', '0'))}" if cuda else "cpu")
    if cuda:
        torch.cuda.set_device(device)
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    if rank == 0:
        build_cache(cfg.data, out / "cache", cfg.net, progress=progress)
    if world > 1:
        dist.barrier()
    n = len(CachedFrames(out / "cache"))
    torch.manual_seed(cfg.seed)
    model = YolactKP(cfg.net).to(device)
    opt = torch.optim.AdamW(model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    steps_per_epoch = max(1, len(_order(n, cfg.seed, 0, rank, world)) // cfg.batch)
    total = steps_per_epoch * cfg.epochs

    def lr_at(step: int) -> float:
        if step < cfg.warmup_steps:
            return cfg.lr * (step + 1) / cfg.warmup_steps
        t = (step - cfg.warmup_steps) / max(1, total - cfg.warmup_steps)
        return cfg.lr * (0.02 + 0.98 * 0.5 * (1 + math.cos(math.pi * min(t, 1.0))))

    step, best, history, gen_state = 0, -1.0, [], None
    last = out / "last.pt"
    if cfg.resume and last.is_file():
        state = torch.load(last, map_location=device, weights_only=False)
        if state["net"] != cfg.net.to_dict():
            raise OrbitsightError(f"{last}: checkpoint of a different network configuration")
        model.load_state_dict(state["model"])
        opt.load_state_dict(state["opt"])
        step, best, history = state["step"], state["best"], state["history"]
        gen_state = state.get("gen")
        if rank == 0:
            print(f"resuming {last} at step {step}", file=sys.stderr)
    net_module = model
    if world > 1:
        model = torch.nn.parallel.DistributedDataParallel(
            model, device_ids=[device.index] if cuda else None)

    def checkpoint(path: Path) -> None:
        if rank == 0:
            _save(path, {"model": net_module.state_dict(), "opt": opt.state_dict(), "step": step,
                         "best": best, "history": history, "net": cfg.net.to_dict(),
                         "gen": gen.get_state(),
                         "config": {k: v for k, v in asdict(cfg).items()
                                    if k not in ("net", "augment")},
                         "augment": asdict(cfg.augment)})

    samples = _Samples(out / "cache", cfg.net, cfg.augment, cfg.seed)
    gen = torch.Generator().manual_seed(cfg.seed)
    if gen_state is not None:
        gen.set_state(gen_state)
    t_start = time.time()
    log = (out / "log.jsonl").open("a") if rank == 0 else None
    while step < total and (cfg.max_steps is None or step < cfg.max_steps):
        epoch, in_epoch = divmod(step, steps_per_epoch)
        order = _order(n, cfg.seed, epoch, rank, world)[: steps_per_epoch * cfg.batch]
        keys = [(epoch, int(i)) for i in order[in_epoch * cfg.batch:]]
        loader = DataLoader(keys, batch_size=cfg.batch, shuffle=False,
                            num_workers=cfg.workers, collate_fn=lambda ks: collate(
                                [samples[k] for k in ks]),
                            worker_init_fn=_worker_init if cfg.workers else None,
                            persistent_workers=False)
        model.train()
        bar = tqdm(loader, desc=f"epoch {epoch + 1}/{cfg.epochs}", unit="step",
                   initial=in_epoch, total=steps_per_epoch, disable=not progress or rank != 0,
                   file=sys.stderr)
        for batch in bar:
            for g in opt.param_groups:
                g["lr"] = lr_at(step)
            outs = model(batch["image"].to(device, non_blocking=True), with_semantic=True)
            loss, terms = yolact_kp_loss(outs, batch, cfg.net, generator=gen)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            torch.nn.utils.clip_grad_norm_(model.parameters(), 10.0)
            opt.step()
            step += 1
            bar.set_postfix(loss=f"{float(loss.detach()):.3f}",
                            **{k: f"{v:.3f}" for k, v in terms.items()})
            if log is not None and step % 20 == 0:
                log.write(json.dumps({"step": step, "epoch": epoch, "lr": lr_at(step),
                                      "loss": float(loss.detach()), **terms,
                                      "elapsed_s": round(time.time() - t_start, 1)}) + "\n")
                log.flush()
            if step % cfg.ckpt_every == 0:
                checkpoint(last)
            if cfg.max_steps is not None and step >= cfg.max_steps:
                break
        epoch_done = step % steps_per_epoch == 0
        if epoch_done and rank == 0 and cfg.val:
            net_module.eval()
            score = score_detector(TorchDetector(net_module, cfg.net, DecodeConfig()), cfg.val,
                                   cfg.val_frames)
            entry = {"epoch": epoch + 1, "step": step, "mask_AP": score["segm"]["AP"],
                     "mask_AP50": score["segm"]["AP50"], "kp_AP": score["keypoints"]["AP"],
                     "elapsed_s": round(time.time() - t_start, 1)}
            history.append(entry)
            print(f"validation epoch {epoch + 1}: mask AP {entry['mask_AP']:.3f} "
                  f"AP50 {entry['mask_AP50']:.3f} keypoint AP {entry['kp_AP']:.3f}",
                  file=sys.stderr)
            if entry["mask_AP"] > best:
                best = entry["mask_AP"]
                checkpoint(out / "best.pt")
        checkpoint(last)
    if log is not None:
        log.close()
    if world > 1:
        dist.destroy_process_group()
    best_path = out / "best.pt"
    return best_path if best_path.is_file() else last
