"""MIMO training data: labelled queries and point clouds (full, partial views, fused views).

Per training instance of a category (canonical frame): queries near the surface and in a padded
box with their labels (``labels.py``), a full surface cloud, and ``n_views`` partial clouds rendered
by the ray-cast RGB-D camera from random viewpoints on the whole sphere with depth noise. Random
SE(3) poses are applied at sampling time (labels are invariant under a joint rotation of cloud,
queries and principal axis; translation is removed by centring). Built by worker processes,
one file per instance in a content-hashed cache directory, so an interrupted build resumes.
"""

from __future__ import annotations

import hashlib
import json
import multiprocessing as mp
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from vil_app.config import to_dict
from vil_app.errors import VilError
from vil_app.io import atomic_save_npz, atomic_write_text
from vil_app.paths import cache_dir

DATA_VERSION = 2  # bump when the label or rendering code changes what a file contains


@dataclass(frozen=True)
class DataConfig:
    """Dataset settings (the cache key is a hash of these plus ``DATA_VERSION``)."""

    category: str = "mug"
    n_instances: int = 240  # train-split instances; the last ``n_val`` are held out for validation
    n_val: int = 16
    n_views: int = 4  # partial views per instance
    cloud_points: int = 1024  # points stored per cloud
    n_surface_queries: int = 2000
    n_box_queries: int = 1000
    n_rays: int = 256  # Fibonacci ray grid for the SCF
    lmax: int = 4  # SH degrees computed (ESCF uses 0..3, the SCF power spectrum 0..4)
    cam_distance: tuple[float, float] = (0.6, 0.9)  # metres
    crop_px: int = 200  # square crop of the Azure Kinect NFOV image around the object
    depth_noise: bool = True
    seed: int = 0


def dataset_key(cfg: DataConfig) -> str:
    blob = json.dumps({"v": DATA_VERSION, **to_dict(cfg)}, sort_keys=True)
    return hashlib.sha1(blob.encode()).hexdigest()[:12]


def dataset_dir(cfg: DataConfig) -> Path:
    return cache_dir("mimo") / f"{cfg.category}-{dataset_key(cfg)}"


def render_partial_cloud(mesh, T_world_obj: np.ndarray, view_dir: np.ndarray, distance: float,
                         crop_px: int, noise: bool, rng: np.random.Generator) -> np.ndarray:
    """Object-segmented points (world frame) from one noisy RGB-D view of ``mesh`` placed at
    ``T_world_obj``, camera at ``distance`` along ``view_dir`` from the mesh centre, looking at it.
    The image is a ``crop_px`` square window (same focal length) of the Azure Kinect NFOV camera."""
    from vil_app.rendering.camera import Intrinsics, backproject, look_at
    from vil_app.rendering.noise import DepthNoise
    from vil_app.rendering.raycast import Renderer, SceneObject, render_rgbd

    K_full = Intrinsics.azure_kinect_nfov()
    K = Intrinsics(crop_px, crop_px, K_full.fx, K_full.fy, (crop_px - 1) / 2.0, (crop_px - 1) / 2.0)
    centre = T_world_obj[:3, :3] @ mesh.bounds.mean(axis=0) + T_world_obj[:3, 3]
    d = view_dir / np.linalg.norm(view_dir)
    up = np.array([0.0, 0.0, 1.0]) if abs(d[2]) < 0.95 else np.array([1.0, 0.0, 0.0])
    T_world_cam = look_at(centre + distance * d, centre, up)
    frame = render_rgbd([SceneObject("obj", mesh, T_world_obj)], K, T_world_cam,
                        noise=DepthNoise() if noise else None, rng=rng, renderer=Renderer(nthreads=1))
    pts_cam = backproject(frame.depth, K, frame.seg == 1)
    return pts_cam @ T_world_cam[:3, :3].T + T_world_cam[:3, 3]


def _fix_count(pts: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray:
    idx = rng.choice(len(pts), n, replace=len(pts) < n)
    return pts[idx]


def build_instance(cfg: DataConfig, index: int, out: Path) -> None:
    """Make and save the data of one training instance (deterministic in cfg.seed and index)."""
    import trimesh

    from vil_app.mimo.labels import MeshLabeler, sample_queries
    from vil_app.objects import get_category

    rng = np.random.default_rng([cfg.seed, index])
    inst = get_category(cfg.category).sample("train", index)
    mesh = inst.mesh
    q = sample_queries(mesh, cfg.n_surface_queries, cfg.n_box_queries, rng)
    lab = MeshLabeler(mesh, inst.principal_axis, n_rays=cfg.n_rays, lmax=cfg.lmax).labels(q)
    full, _ = trimesh.sample.sample_surface(mesh, cfg.cloud_points, seed=int(rng.integers(2**31)))
    partial = np.zeros((cfg.n_views, cfg.cloud_points, 3), np.float32)
    counts = np.zeros(cfg.n_views, np.int32)
    for v in range(cfg.n_views):
        for _attempt in range(10):
            d = rng.normal(size=3)
            pts = render_partial_cloud(mesh, np.eye(4), d, float(rng.uniform(*cfg.cam_distance)),
                                       cfg.crop_px, cfg.depth_noise, rng)
            if len(pts) >= 64:
                break
        else:
            raise VilError(f"instance {index} of {cfg.category}: no view shows it; check crop_px/cam_distance")
        counts[v] = min(len(pts), cfg.cloud_points)
        partial[v] = _fix_count(pts, cfg.cloud_points, rng)
    atomic_save_npz(out, **{
        "queries": q.astype(np.float32), "occ": lab.occupancy.astype(np.uint8),
        "sdf": lab.sdf.astype(np.float32), "cdd": lab.cdd.astype(np.float32),
        "sh": lab.sh.astype(np.float32), "full": full.astype(np.float32),
        "partial": partial, "partial_counts": counts,
        "principal_axis": np.asarray(inst.principal_axis, np.float32),
    })


def _worker(args: tuple[dict, int, str]) -> int:
    import torch

    torch.set_num_threads(1)
    from vil_app.config import from_dict

    cfg_d, index, out = args
    build_instance(from_dict(DataConfig, cfg_d), index, Path(out))
    return index


def build_dataset(cfg: DataConfig, workers: int = 2, progress: bool = True) -> Path:
    """Build (or finish building) the dataset; returns its directory. Existing instance files are
    kept, so an interrupted build resumes where it stopped."""
    d = dataset_dir(cfg)
    atomic_write_text(d / "config.json", json.dumps({"version": DATA_VERSION, **to_dict(cfg)}, indent=2))
    todo = [i for i in range(cfg.n_instances) if not (d / f"inst_{i:04d}.npz").exists()]
    if todo:
        jobs = [(to_dict(cfg), i, str(d / f"inst_{i:04d}.npz")) for i in todo]
        from tqdm import tqdm

        bar = tqdm(total=len(jobs), desc=f"mimo data {cfg.category}", disable=not progress)
        if workers <= 1:
            for j in jobs:
                _worker(j)
                bar.update()
        else:
            with mp.get_context("spawn").Pool(min(workers, 2)) as pool:
                for _ in pool.imap_unordered(_worker, jobs):
                    bar.update()
        bar.close()
    return d


@dataclass
class MimoData:
    """All instances of a dataset stacked in memory."""

    queries: np.ndarray  # (I, Q, 3)
    occ: np.ndarray  # (I, Q)
    sdf: np.ndarray
    cdd: np.ndarray
    sh: np.ndarray  # (I, Q, K)
    full: np.ndarray  # (I, P, 3)
    partial: np.ndarray  # (I, V, P, 3)
    partial_counts: np.ndarray  # (I, V)

    def __len__(self) -> int:
        return len(self.queries)

    def subset(self, idx: np.ndarray) -> "MimoData":
        return MimoData(*(getattr(self, f)[idx] for f in self.__dataclass_fields__))


def load_dataset(cfg: DataConfig) -> MimoData:
    d = dataset_dir(cfg)
    files = [d / f"inst_{i:04d}.npz" for i in range(cfg.n_instances)]
    missing = [f.name for f in files if not f.exists()]
    if missing:
        raise VilError(f"MIMO dataset {d} is incomplete ({len(missing)} instances missing); "
                       f"build it with: vil-app train-mimo --category {cfg.category} (it builds first)")
    arrays: dict[str, list[np.ndarray]] = {k: [] for k in MimoData.__dataclass_fields__}
    for f in files:
        with np.load(f) as z:
            for k in arrays:
                arrays[k].append(z[k])
    return MimoData(**{k: np.stack(v) for k, v in arrays.items()})


def sample_batch(data: MimoData, rng: np.random.Generator, batch: int, n_points: int, n_queries: int,
                 p_partial: float = 0.6, p_fused: float = 0.2, rotate: bool = True,
                 second_sample: bool = False) -> dict[str, np.ndarray]:
    """A training batch in metres, world frame = a random rotation of the canonical frame.

    Returns ``points`` (B, N, 3), ``queries`` (B, M, 3) and label arrays (B, M[, K]); with
    ``second_sample`` also ``points2``: another subsample of the same cloud in the same pose."""
    I, V, P = data.partial.shape[:3]
    inst = rng.integers(0, I, size=batch)
    pts = np.zeros((batch, n_points, 3), np.float32)
    pts2 = np.zeros((batch, n_points, 3), np.float32)
    qidx = np.stack([rng.choice(data.queries.shape[1], n_queries, replace=False) for _ in range(batch)])
    for b, i in enumerate(inst):
        u = rng.random()
        if u < p_partial:
            v = rng.integers(V)
            src = data.partial[i, v, : data.partial_counts[i, v]]
        elif u < p_partial + p_fused:
            vs = rng.choice(V, size=min(V, int(rng.integers(2, 4))), replace=False)
            src = np.concatenate([data.partial[i, v, : data.partial_counts[i, v]] for v in vs])
        else:
            src = data.full[i]
        pts[b] = src[rng.choice(len(src), n_points, replace=len(src) < n_points)]
        if second_sample:  # another subsample of the same cloud (latent-consistency loss)
            pts2[b] = src[rng.choice(len(src), n_points, replace=len(src) < n_points)]
    q = np.take_along_axis(data.queries[inst], qidx[..., None], axis=1)
    if rotate:
        from scipy.spatial.transform import Rotation

        R = Rotation.random(batch, random_state=rng).as_matrix().astype(np.float32)
        pts = np.einsum("bij,bnj->bni", R, pts)
        pts2 = np.einsum("bij,bnj->bni", R, pts2)
        q = np.einsum("bij,bnj->bni", R, q)
    take = lambda a: np.take_along_axis(a[inst], qidx if a.ndim == 2 else qidx[..., None], axis=1)
    out = {"points": pts, "queries": q, "occ": take(data.occ).astype(np.float32), "sdf": take(data.sdf),
           "cdd": take(data.cdd), "sh": take(data.sh)}
    if second_sample:
        out["points2"] = pts2
    return out

