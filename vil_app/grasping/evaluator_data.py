"""Sim-labelled grasps for the grasp evaluation network, cached per object instance.

For each category and ``train``-split instance: antipodal candidates (half of the instances with
the thumb open, half with it preshaped as for rim grasps, so both hand configurations the
trials use are covered), a share of them perturbed (1-3 cm, 10-30 deg) to add near-miss
negatives, each tested in a SAPIEN grasp trial with the matching thumb preshape. One
``<category>_<index>.npz`` per instance in ``cache_dir("evaluator")/<data key>/`` holds the poses,
labels, failure reasons and the preshape; existing files are skipped, so an interrupted run
resumes where it stopped.
"""

from __future__ import annotations

import hashlib
import json
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from vil_app.config import to_dict
from vil_app.errors import VilError
from vil_app.geometry.se3 import make_T, rotvec_to_matrix
from vil_app.grasping.antipodal import AntipodalConfig, sample_antipodal_grasps
from vil_app.grasping.hand_model import load_hand
from vil_app.io import atomic_save_npz, atomic_write_text
from vil_app.paths import cache_dir

THUMB_PRESHAPES: tuple[float, float] = (0.0, 0.35)


@dataclass(frozen=True)
class EvaluatorDataConfig:
    categories: tuple[str, ...] = ("mug", "bottle", "bowl", "container")
    instances_per_category: int = 60  # train-split instances 0..n-1
    # per-category exceptions to ``instances_per_category``, e.g. (("bowl", 20),): the targets
    # (bowls, containers) are never grasped in the tasks and cost as much per instance
    instances_by_category: tuple[tuple[str, int], ...] = ()
    grasps_per_instance: int = 40
    perturbed_fraction: float = 0.3
    perturb_translation: tuple[float, float] = (0.01, 0.03)  # m
    perturb_rotation_deg: tuple[float, float] = (10.0, 30.0)
    sampler: AntipodalConfig = field(default_factory=lambda: AntipodalConfig(n_candidates=64, n_surface_points=600, max_rounds=6))
    seed: int = 0


def n_instances(cfg: EvaluatorDataConfig, category: str) -> int:
    """Train-split instances of ``category`` the data covers."""
    return dict(cfg.instances_by_category).get(category, cfg.instances_per_category)


def parse_instances(spec: str) -> tuple[int, tuple[tuple[str, int], ...]]:
    """``"120"`` or ``"120,bowl=20,container=20"`` -> (default count, per-category counts)."""
    default, by_cat = None, []
    for part in (p.strip() for p in spec.split(",") if p.strip()):
        name, sep, value = part.partition("=")
        try:
            if sep:
                by_cat.append((name.strip(), int(value)))
            else:
                default = int(name)
        except ValueError:
            raise VilError(f"--instances: {part!r} is neither a count nor category=count") from None
    if default is None and not by_cat:
        raise VilError("--instances: give a count, e.g. 60 or 120,bowl=20")
    return (EvaluatorDataConfig.instances_per_category if default is None else default), tuple(by_cat)


def data_key(cfg: EvaluatorDataConfig) -> str:
    """Short hash of everything that changes the labels (not the categories or the instance
    counts: each instance's file depends only on its category, index and the rest)."""
    d = to_dict(cfg)
    d.pop("instances_per_category")
    d.pop("instances_by_category")
    d.pop("categories")
    return hashlib.sha1(json.dumps(d, sort_keys=True).encode()).hexdigest()[:10]


def data_dir(cfg: EvaluatorDataConfig) -> Path:
    return cache_dir("evaluator") / data_key(cfg)


def perturb_poses(T: np.ndarray, rng: np.random.Generator, trans: tuple[float, float],
                  rot_deg: tuple[float, float]) -> np.ndarray:
    """Each pose moved by a random translation and rotated about its grasp frame origin, with
    magnitudes uniform in the given ranges and random directions."""
    out = np.empty_like(T)
    for i in range(T.shape[0]):
        u = rng.normal(size=3)
        u /= np.linalg.norm(u)
        a = rng.normal(size=3)
        a /= np.linalg.norm(a)
        d = make_T(rotvec_to_matrix(a * np.radians(rng.uniform(*rot_deg))), u * rng.uniform(*trans))
        out[i] = T[i] @ d
    return out


def instance_grasps(category: str, index: int, cfg: EvaluatorDataConfig) -> tuple[np.ndarray, float]:
    """The poses to try on one instance and the thumb preshape they were sampled for."""
    from vil_app.objects import get_category

    obj = get_category(category).sample("train", index)
    seq = np.random.SeedSequence([cfg.seed, index, int(hashlib.sha1(category.encode()).hexdigest()[:8], 16)])
    rng = np.random.default_rng(seq)
    preshape = THUMB_PRESHAPES[index % 2]
    hand = load_hand(thumb_preshape=preshape)
    cand = sample_antipodal_grasps(obj.mesh, hand, cfg.sampler, seed=int(rng.integers(2**31)))
    n = min(cfg.grasps_per_instance, len(cand))
    poses = cand.poses[rng.choice(len(cand), n, replace=False)]
    k = round(cfg.perturbed_fraction * n)
    if k:
        poses[:k] = perturb_poses(poses[:k], rng, cfg.perturb_translation, cfg.perturb_rotation_deg)
    return poses, preshape


def generate_evaluator_data(cfg: EvaluatorDataConfig, workers: int = 1, log: bool = True) -> Path:
    """Run the grasp trials for every instance without a cached file; returns the data dir."""
    from vil_app.objects import get_category
    from vil_app.sim.grasp_trial import GraspTrialConfig, run_grasp_trials

    out = data_dir(cfg)
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_text(out / "config.json", json.dumps(to_dict(cfg), indent=1))
    for i in range(max((n_instances(cfg, c) for c in cfg.categories), default=0)):
        for cat in cfg.categories:
            path = out / f"{cat}_{i:04d}.npz"
            if i >= n_instances(cfg, cat) or path.exists():
                continue
            t0 = time.perf_counter()
            obj = get_category(cat).sample("train", i)
            try:
                poses, preshape = instance_grasps(cat, i, cfg)
            except VilError as e:  # an instance the sampler cannot grasp: recorded as empty
                if log:
                    print(f"{cat} {i}: no candidates ({e})", flush=True)
                atomic_save_npz(path, poses=np.zeros((0, 4, 4)), labels=np.zeros(0, bool),
                                reasons=np.zeros(0, dtype="U24"), preshape=np.float64(0.0))
                continue
            res = run_grasp_trials(obj, poses, GraspTrialConfig(preshape_thumb=preshape), seed=cfg.seed + i,
                                   workers=workers)
            labels = np.array([r.success for r in res], dtype=bool)
            reasons = np.array([r.reason for r in res], dtype="U24")
            atomic_save_npz(path, poses=poses, labels=labels, reasons=reasons, preshape=np.float64(preshape))
            if log:
                print(f"{cat} {i}: {labels.sum()}/{len(labels)} succeeded, {time.perf_counter() - t0:.1f} s", flush=True)
    return out


@dataclass(frozen=True, eq=False)
class LabelledGrasps:
    """All cached trials: per grasp its category, instance index, pose, label, reason."""

    categories: np.ndarray
    indices: np.ndarray
    poses: np.ndarray
    labels: np.ndarray
    reasons: np.ndarray


def load_evaluator_data(cfg: EvaluatorDataConfig) -> LabelledGrasps:
    d = data_dir(cfg)
    cats, idx, poses, labels, reasons = [], [], [], [], []
    for cat in cfg.categories:
        for i in range(n_instances(cfg, cat)):
            p = d / f"{cat}_{i:04d}.npz"
            if not p.exists():
                continue
            with np.load(p) as z:
                n = len(z["labels"])
                cats += [cat] * n
                idx += [i] * n
                poses.append(z["poses"])
                labels.append(z["labels"])
                reasons.append(z["reasons"])
    if not poses:
        return LabelledGrasps(np.zeros(0, "U16"), np.zeros(0, int), np.zeros((0, 4, 4)), np.zeros(0, bool), np.zeros(0, "U24"))
    return LabelledGrasps(np.array(cats), np.array(idx), np.concatenate(poses), np.concatenate(labels),
                          np.concatenate(reasons))


if __name__ == "__main__":
    import sys

    n = int(sys.argv[1]) if len(sys.argv) > 1 else EvaluatorDataConfig.instances_per_category
    cats = tuple(sys.argv[2].split(",")) if len(sys.argv) > 2 else EvaluatorDataConfig.categories
    generate_evaluator_data(EvaluatorDataConfig(categories=cats, instances_per_category=n), workers=1)
