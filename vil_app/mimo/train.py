"""MIMO training: data build, Kendall-weighted multi-branch loss, validation, checkpoints, resume,
DDP (``torchrun --nproc_per_node 2 -m vil_app.mimo.train --category mug``; gloo on CPU, nccl on
GPU), and export of small fp16 weights with a model card.

Deterministic by seed: initial weights from ``torch.manual_seed(seed)``, batch ``s`` of rank ``r``
from ``numpy.random.default_rng([seed, s, r])``, so a resumed run continues exactly.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
import torch
from torch import nn

from vil_app.config import load_config, save_config, to_dict
from vil_app.errors import VilError
from vil_app.io import atomic_path, atomic_write_text
from vil_app.mimo.dataset import (
    DataConfig,
    MimoData,
    build_dataset,
    dataset_dir,
    load_dataset,
    sample_batch,
)
from vil_app.mimo.labels import power_spectrum
from vil_app.mimo.model import MimoNet, ModelConfig
from vil_app.paths import WEIGHTS_DIR, cache_dir


@dataclass(frozen=True)
class OptimConfig:
    """Optimisation settings (sized for one CPU thread)."""

    steps: int = 2500
    batch: int = 8  # clouds per step (per process under DDP)
    n_points: int = 512  # input points per cloud
    n_queries: int = 512  # labelled queries per cloud
    lr: float = 1e-3
    lr_final_frac: float = 0.1  # cosine decay to lr * this
    p_partial: float = 0.6  # share of partial single-view inputs (rest: fused views, full clouds)
    p_fused: float = 0.2
    val_every: int = 250
    val_batches: int = 4
    ckpt_every: int = 100
    grad_clip: float = 1.0
    # weight of the latent-consistency loss: two subsamples of the same cloud must give the same
    # latent (relative squared difference); 0 = off. Without it the latent's orientation about a
    # near-symmetric object follows sampling noise, and pose transfer cannot find the true pose.
    consistency: float = 0.0


@dataclass(frozen=True)
class TrainConfig:
    """Everything that defines a MIMO training run."""

    seed: int = 0
    threads: int = 1  # torch threads per process
    workers: int = 2  # dataset build processes (at most 2)
    data: DataConfig = field(default_factory=DataConfig)
    model: ModelConfig = field(default_factory=ModelConfig)
    optim: OptimConfig = field(default_factory=OptimConfig)


def resolve_config(category: str, variant: str, config_path: Path | None, overrides: tuple[str, ...] = ()) -> TrainConfig:
    """Defaults <- YAML <- overrides, with category and variant set from the arguments."""
    cfg = load_config(TrainConfig, config_path, overrides)
    return replace(cfg, data=replace(cfg.data, category=category), model=replace(cfg.model, variant=variant))


def targets_from_batch(batch: dict[str, np.ndarray], mcfg: ModelConfig) -> dict[str, torch.Tensor]:
    sh = batch["sh"]
    return {
        "occ": torch.from_numpy(batch["occ"]),
        "sdf": torch.from_numpy(batch["sdf"] * mcfg.scale),
        "escf": torch.from_numpy(np.ascontiguousarray(sh[..., : (mcfg.escf_lmax + 1) ** 2])),
        "cdd": torch.from_numpy(batch["cdd"]),
        "scf": torch.from_numpy(power_spectrum(sh.reshape(-1, sh.shape[-1]), mcfg.scf_degrees)
                                .reshape(sh.shape[0], sh.shape[1], -1).astype(np.float32)),
    }


def prepare_inputs(points: np.ndarray, queries: np.ndarray, scale: float) -> tuple[torch.Tensor, torch.Tensor]:
    """Centre each cloud on its mean (translation invariance) and scale to network units."""
    c = points.mean(axis=1, keepdims=True)
    return (torch.from_numpy(((points - c) * scale).astype(np.float32)),
            torch.from_numpy(((queries - c) * scale).astype(np.float32)))


def prepare_points(points: np.ndarray, scale: float) -> torch.Tensor:
    """The cloud part of :func:`prepare_inputs` alone (for a second subsample of a batch)."""
    return torch.from_numpy(((points - points.mean(axis=1, keepdims=True)) * scale).astype(np.float32))


class TrainStep(nn.Module):
    """Wraps the net so DDP sees one forward: points, queries, targets -> loss dict."""

    def __init__(self, net: MimoNet, consistency: float = 0.0) -> None:
        super().__init__()
        self.net = net
        self.consistency = consistency

    def forward(self, pts: torch.Tensor, q: torch.Tensor, targets: dict[str, torch.Tensor],
                pts2: torch.Tensor | None = None) -> dict[str, torch.Tensor]:
        code = self.net.encode(pts)
        out = self.net.losses(code, q, targets)
        if pts2 is not None:
            z1, z2 = code.z, self.net.encoder(pts2)
            out["consistency"] = latent_consistency(z1, z2)
            out["total"] = out["total"] + self.consistency * out["consistency"]
        return out


def latent_consistency(z1: torch.Tensor, z2: torch.Tensor) -> torch.Tensor:
    """Mean over the batch of |z1 - z2|^2 / (|z1|^2 + |z2|^2): scale-free, so shrinking the latent
    does not lower it."""
    num = (z1 - z2).pow(2).sum(dim=(1, 2))
    den = z1.pow(2).sum(dim=(1, 2)) + z2.pow(2).sum(dim=(1, 2)) + 1e-8
    return (num / den).mean()


def _resumable(saved: dict, now: dict) -> bool:
    """A checkpoint resumes under the same config, or with more ``optim.steps`` (a longer run;
    the cosine schedule is then stretched to the new length)."""
    a = {**saved, "optim": {k: v for k, v in saved["optim"].items() if k != "steps"}}
    b = {**now, "optim": {k: v for k, v in now["optim"].items() if k != "steps"}}
    return a == b and now["optim"]["steps"] >= saved["optim"]["steps"]


def _lr(cfg: OptimConfig, step: int) -> float:
    a = 0.5 * (1 + math.cos(math.pi * min(step / max(cfg.steps, 1), 1.0)))
    return cfg.lr * (cfg.lr_final_frac + (1 - cfg.lr_final_frac) * a)


@torch.no_grad()
def validate(net: MimoNet, val: MimoData, cfg: TrainConfig) -> dict[str, float]:
    """Held-out instances, fixed batches: per-branch losses and occupancy IoU on the queries."""
    net.eval()
    rng = np.random.default_rng([cfg.seed, 999_999])
    sums: dict[str, float] = {}
    inter = union = 0.0
    for _ in range(cfg.optim.val_batches):
        b = sample_batch(val, rng, cfg.optim.batch, cfg.optim.n_points, cfg.optim.n_queries,
                         cfg.optim.p_partial, cfg.optim.p_fused, second_sample=True)
        pts, q = prepare_inputs(b["points"], b["queries"], cfg.model.scale)
        tg = targets_from_batch(b, cfg.model)
        z = net.encode(pts)
        for k, v in net.losses(z, q, tg).items():
            sums[k] = sums.get(k, 0.0) + float(v)
        z2 = net.encoder(prepare_points(b["points2"], cfg.model.scale))
        sums["consistency"] = sums.get("consistency", 0.0) + float(latent_consistency(z.z, z2))
        occ = net(z, q, heads=("occ",))["occ"] > 0
        gt = tg["occ"] > 0.5
        inter += float((occ & gt).sum())
        union += float((occ | gt).sum())
    net.train()
    out = {f"val_{k}": v / cfg.optim.val_batches for k, v in sums.items()}
    out["val_iou"] = inter / max(union, 1.0)
    return out


def _dist_info() -> tuple[int, int, bool]:
    """(rank, world size, distributed) from the torchrun launcher's environment."""
    if "RANK" in os.environ and "WORLD_SIZE" in os.environ:
        return int(os.environ["RANK"]), int(os.environ["WORLD_SIZE"]), True
    return 0, 1, False


def default_run_dir(category: str, variant: str) -> Path:
    return cache_dir("mimo/runs") / f"{category}_{variant}"


def train(cfg: TrainConfig, out_dir: Path, resume: bool = False, progress: bool = True,
          device: str = "cpu", stop_after: int | None = None) -> dict[str, float]:
    """Train one model; checkpoints to ``out_dir/ckpt.pt`` and returns the latest metrics.
    ``stop_after``: leave after this many steps of this call (checkpointed; ``resume`` goes on)."""
    torch.set_num_threads(cfg.threads)
    MimoNet(cfg.model)  # a bad model setting fails here, before any file is written or data built
    rank, world, distributed = _dist_info()
    if distributed:
        import torch.distributed as dist

        if not dist.is_initialized():
            dist.init_process_group("nccl" if device.startswith("cuda") else "gloo")
        if device.startswith("cuda"):
            device = f"cuda:{int(os.environ.get('LOCAL_RANK', '0'))}"
    out_dir = Path(out_dir)
    ckpt_path = out_dir / "ckpt.pt"
    if rank == 0:
        out_dir.mkdir(parents=True, exist_ok=True)
        if ckpt_path.exists() and not resume:
            raise VilError(f"{ckpt_path} exists; pass --resume to continue it or choose another --out")
        save_config(cfg, out_dir / "config.yaml")
        build_dataset(cfg.data, workers=cfg.workers, progress=progress)
    if distributed:
        dist.barrier()
    data = load_dataset(cfg.data)
    n_val = min(cfg.data.n_val, len(data) - 1)
    train_data = data.subset(np.arange(len(data) - n_val))
    val_data = data.subset(np.arange(len(data) - n_val, len(data)))

    torch.manual_seed(cfg.seed)
    net = MimoNet(cfg.model).to(device)
    opt = torch.optim.Adam(net.parameters(), lr=cfg.optim.lr)
    step, elapsed, history = 0, 0.0, []
    if resume and ckpt_path.exists():
        ck = torch.load(ckpt_path, map_location=device, weights_only=False)
        if not _resumable(ck["config"], to_dict(cfg)):
            raise VilError(f"{ckpt_path} was made with a different config (only optim.steps may grow "
                           "to continue a run); start a new --out")
        net.load_state_dict(ck["model"])
        opt.load_state_dict(ck["optim"])
        step, elapsed, history = ck["step"], ck["elapsed_s"], ck["history"]
    step_mod: nn.Module = TrainStep(net, cfg.optim.consistency)
    if distributed:
        from torch.nn.parallel import DistributedDataParallel

        step_mod = DistributedDataParallel(step_mod)

    def save() -> None:
        if rank != 0:
            return
        with atomic_path(ckpt_path) as tmp:
            torch.save({"config": to_dict(cfg), "model": net.state_dict(), "optim": opt.state_dict(),
                        "step": step, "elapsed_s": elapsed, "history": history}, tmp)

    from tqdm import tqdm

    bar = tqdm(total=cfg.optim.steps, initial=step, desc=f"train {cfg.data.category}/{cfg.model.variant}",
               disable=not progress or rank != 0, mininterval=5.0)
    log_path = out_dir / "metrics.jsonl"
    t0 = time.time()
    last: dict[str, float] = {}
    end = cfg.optim.steps if stop_after is None else min(cfg.optim.steps, step + stop_after)
    while step < end:
        rng = np.random.default_rng([cfg.seed, step, rank])
        cons = cfg.optim.consistency > 0
        b = sample_batch(train_data, rng, cfg.optim.batch, cfg.optim.n_points, cfg.optim.n_queries,
                         cfg.optim.p_partial, cfg.optim.p_fused, second_sample=cons)
        pts, q = prepare_inputs(b["points"], b["queries"], cfg.model.scale)
        pts2 = prepare_points(b["points2"], cfg.model.scale).to(device) if cons else None
        tg = {k: v.to(device) for k, v in targets_from_batch(b, cfg.model).items()}
        for g in opt.param_groups:
            g["lr"] = _lr(cfg.optim, step)
        losses = step_mod(pts.to(device), q.to(device), tg, pts2)
        opt.zero_grad(set_to_none=True)
        losses["total"].backward()
        torch.nn.utils.clip_grad_norm_(net.parameters(), cfg.optim.grad_clip)
        opt.step()
        step += 1
        now = time.time()
        elapsed += now - t0
        t0 = now
        last = {k: float(v.detach()) for k, v in losses.items()}
        bar.update()
        bar.set_postfix(loss=f"{last['total']:.3f}", occ=f"{last['occ']:.3f}")
        if step % cfg.optim.val_every == 0 or step == cfg.optim.steps:
            if rank == 0:
                m = {"step": step, "elapsed_s": round(elapsed, 1), **{f"train_{k}": v for k, v in last.items()},
                     **validate(net, val_data, cfg)}
                history.append(m)
                with open(log_path, "a") as f:
                    f.write(json.dumps(m) + "\n")
                bar.write(" ".join(f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}" for k, v in m.items()))
            t0 = time.time()
        if step % cfg.optim.ckpt_every == 0 or step == end:
            save()
    bar.close()
    if distributed:
        _check_replicas(net, out_dir, rank, world)
    return history[-1] if history else last


def _check_replicas(net: MimoNet, out_dir: Path, rank: int, world: int) -> None:
    """All-gather the flat parameters; rank 0 records the largest difference between replicas."""
    import torch.distributed as dist

    flat = torch.cat([p.detach().reshape(-1) for p in net.parameters()]).cpu()
    gathered = [torch.zeros_like(flat) for _ in range(world)]
    dist.all_gather(gathered, flat)
    if rank == 0:
        diff = max(float((g - gathered[0]).abs().max()) for g in gathered)
        atomic_write_text(out_dir / "ddp_replicas.json", json.dumps({"world_size": world, "max_abs_diff": diff}))
    dist.barrier()


def export_weights(run_dir: Path, dest_dir: Path = WEIGHTS_DIR / "mimo", command: str = "") -> Path:
    """Write ``<category>_<variant>.pt`` (fp16 state dict + config) and a model card ``.md``."""
    ck = torch.load(Path(run_dir) / "ckpt.pt", map_location="cpu", weights_only=False)
    from vil_app.config import from_dict

    cfg = from_dict(TrainConfig, ck["config"])
    if ck["step"] < cfg.optim.steps:
        raise VilError(f"run {run_dir} is not finished ({ck['step']}/{cfg.optim.steps} steps); resume it first")
    name = f"{cfg.data.category}_{cfg.model.variant}"
    state = {k: v.half() if v.is_floating_point() else v for k, v in ck["model"].items()}
    dest_dir.mkdir(parents=True, exist_ok=True)
    path = dest_dir / f"{name}.pt"
    meta = {"steps": ck["step"], "train_time_s": round(ck["elapsed_s"], 1), "final": ck["history"][-1] if ck["history"] else {},
            "dataset": dataset_dir(cfg.data).name}
    with atomic_path(path) as tmp:
        torch.save({"config": to_dict(cfg), "state": state, "meta": meta}, tmp)
    final = meta["final"]
    lines = [
        f"# MIMO weights: {cfg.data.category} / {cfg.model.variant}", "",
        f"- File: `{path.name}` ({path.stat().st_size / 1e6:.2f} MB, fp16)",
        f"- Variant `{cfg.model.variant}`; encoder VN channels {cfg.model.hidden_enc}, latent {cfg.model.latent}, "
        f"k-NN {cfg.model.knn}, decoder width {cfg.model.hidden_dec}, shared blocks {cfg.model.shared_blocks}, "
        f"head blocks {cfg.model.head_blocks}",
        f"- Data: {cfg.data.n_instances} `train`-split instances ({cfg.data.n_val} held out for validation), "
        f"{cfg.data.n_views} noisy partial views each (Azure Kinect NFOV crop, {cfg.data.cam_distance[0]}-"
        f"{cfg.data.cam_distance[1]} m, random viewpoints on the sphere) + full + fused clouds; "
        f"{cfg.data.n_surface_queries}+{cfg.data.n_box_queries} labelled queries per instance; "
        f"SCF from {cfg.data.n_rays} rays; cache `{meta['dataset']}`",
        f"- Training: {ck['step']} steps, batch {cfg.optim.batch} x {cfg.optim.n_points} points x "
        f"{cfg.optim.n_queries} queries, Adam lr {cfg.optim.lr} cosine to x{cfg.optim.lr_final_frac}, seed {cfg.seed}",
        f"- Training time on the shared 2-core CPU (1 torch thread): {ck['elapsed_s'] / 60:.1f} min "
        f"(dataset build not included)",
        "- Final validation (held-out train-split instances, mixed partial/fused/full inputs): "
        + ", ".join(f"{k}={v:.4g}" for k, v in final.items() if k.startswith("val_")),
        "", "Reproduce:", "", "```", command or f"vil-app train-mimo --category {cfg.data.category} "
        f"--variant {cfg.model.variant} --config configs/mimo/{cfg.data.category}.yaml --ship", "```", "",
        "Full resolved config:", "", "```json", json.dumps(to_dict(cfg), indent=1), "```", "",
    ]
    atomic_write_text(dest_dir / f"{name}.md", "\n".join(lines))
    return path


@contextmanager
def torn_down_process_group() -> Iterator[None]:
    """Destroy the process group ``train`` opened under torchrun, on every path out. A rank that
    leaves with gloo's threads still alive aborts at interpreter exit ("terminate called without an
    active exception") and hides the Python traceback that says why it stopped."""
    try:
        yield
    finally:
        if _dist_info()[2]:
            import torch.distributed as dist

            if dist.is_initialized():
                dist.destroy_process_group()


def main(argv: list[str] | None = None) -> None:
    """Entry for ``python -m vil_app.mimo.train`` / ``torchrun ... -m vil_app.mimo.train``."""
    p = argparse.ArgumentParser(description="Train a MIMO model (DDP-aware).")
    p.add_argument("--category", required=True)
    p.add_argument("--variant", default="mimo4")
    p.add_argument("--config", type=Path, default=None)
    p.add_argument("--out", type=Path, default=None)
    p.add_argument("--resume", action="store_true")
    p.add_argument("--ship", action="store_true")
    p.add_argument("--device", default="cpu")
    p.add_argument("--set", action="append", default=[], help="override key.sub=value")
    p.add_argument("--no-progress", action="store_true")
    a = p.parse_args(argv)
    cfg = resolve_config(a.category, a.variant, a.config, tuple(a.set))
    out = a.out or default_run_dir(a.category, a.variant)
    with torn_down_process_group():
        train(cfg, out, resume=a.resume, progress=not a.no_progress, device=a.device)
        if a.ship and _dist_info()[0] == 0:
            print(f"shipped {export_weights(out)}")


if __name__ == "__main__":
    main()
