"""The occupancy threshold of a trained MIMO model, chosen on its held-out validation instances.

The decoder's occupancy is under-confident on thin parts: at the textbook threshold of 0.5 the
walls of a mug fall apart into holes (on 6 execute trials of pour_mug a quarter of the true
surface lay more than 1 cm from the reconstruction, whose volume was half the mug's). So each
shipped model carries the threshold that maximises volumetric IoU on partial views of the
``train``-split instances it was validated on (never trained on), in its ``meta``, and
``MiseConfig(threshold=None)`` reconstructs at it.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import torch

from vil_app.errors import VilError
from vil_app.io import atomic_path, atomic_write_text
from vil_app.mimo.field import THRESHOLD_KEY, VALIDATION_IOU_KEY, MimoField, load_field_file

if TYPE_CHECKING:
    import trimesh


@dataclass(frozen=True)
class CalibrationConfig:
    views: int = 3
    """Partial views per validation instance (random pose, viewpoint and distance)."""
    queries: int = 20000
    """Uniform query points per view in the instance's bounding box, padded by ``pad``."""
    pad: float = 0.15
    thresholds: tuple[float, ...] = tuple(np.round(np.arange(0.15, 0.71, 0.05), 2))
    seed: int = 0


@dataclass(frozen=True)
class Calibration:
    threshold: float
    iou: dict[float, float] = field(default_factory=dict)
    """Mean IoU of the occupied query points at each threshold tried."""
    instances: tuple[int, ...] = ()
    views: int = 0


def _inside(mesh: trimesh.Trimesh, x: np.ndarray) -> np.ndarray:
    import open3d as o3d

    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(np.asarray(mesh.vertices, np.float32)),
                        o3d.core.Tensor(np.asarray(mesh.faces, np.uint32)))
    return scene.compute_occupancy(o3d.core.Tensor(x.astype(np.float32)), nsamples=3).numpy() > 0.5


def calibrate_threshold(f: MimoField, n_instances: int, n_val: int,
                        cfg: CalibrationConfig = CalibrationConfig()) -> Calibration:
    """IoU of {occupancy >= t} against the true solid, over thresholds ``cfg.thresholds``, on
    partial views of the model's validation instances (the last ``n_val`` of ``n_instances``)."""
    from vil_app.geometry.se3 import make_T, random_rotation
    from vil_app.mimo.dataset import render_partial_cloud
    from vil_app.objects import get_category

    if n_val < 1:
        raise VilError(f"model {f.category}/{f.variant} has no validation instances to calibrate on")
    cat = get_category(f.category)
    idx = tuple(range(n_instances - n_val, n_instances))
    ts = np.asarray(cfg.thresholds, dtype=np.float64)
    scores: list[np.ndarray] = []
    for i in idx:
        inst = cat.sample("train", i)
        for v in range(cfg.views):
            rng = np.random.default_rng([cfg.seed, i, v])
            T_wo = make_T(random_rotation(rng), np.array([0.5, 0.0, 0.4]) + rng.uniform(-0.1, 0.1, 3))
            gt = inst.mesh.copy().apply_transform(T_wo)
            partial = np.zeros((0, 3))
            for _ in range(8):
                partial = render_partial_cloud(inst.mesh, T_wo, rng.normal(size=3), float(rng.uniform(0.6, 0.9)),
                                               320, True, rng)
                if len(partial) >= 64:
                    break
            if len(partial) < 64:
                continue
            lo, hi = gt.bounds
            ext = hi - lo
            x = rng.uniform(lo - cfg.pad * ext, hi + cfg.pad * ext, size=(cfg.queries, 3))
            inside = _inside(gt, x)
            occ = f.occupancy(f.encode(partial), x)
            pred = occ[None, :] >= ts[:, None]
            i_v = (pred & inside[None]).sum(axis=1)
            u_v = (pred | inside[None]).sum(axis=1)
            scores.append(i_v / np.maximum(u_v, 1))
    if not scores:
        raise VilError(f"no usable partial view of the {f.category} validation instances")
    mean = np.mean(scores, axis=0)
    best = float(ts[int(np.argmax(mean))])
    return Calibration(best, {float(t): float(m) for t, m in zip(ts, mean)}, idx, cfg.views)


def calibrate_weights(path: Path, cfg: CalibrationConfig = CalibrationConfig(), write: bool = False) -> Calibration:
    """Calibrate the model in ``path`` (a shipped ``.pt``); with ``write`` the threshold goes into
    its ``meta`` (and a line into its model card beside it)."""
    path = Path(path)
    ck = torch.load(path, map_location="cpu", weights_only=False)
    f = load_field_file(path)
    data = ck["config"]["data"]
    cal = calibrate_threshold(f, int(data["n_instances"]), int(data["n_val"]), cfg)
    if write:
        ck.setdefault("meta", {})[THRESHOLD_KEY] = cal.threshold
        ck["meta"]["occupancy_threshold_iou"] = {str(k): round(v, 4) for k, v in cal.iou.items()}
        ck["meta"][VALIDATION_IOU_KEY] = round(cal.iou[cal.threshold], 4)
        with atomic_path(path) as tmp:
            torch.save(ck, tmp)
        card = path.with_suffix(".md")
        if card.is_file():
            lines = [ln for ln in card.read_text().splitlines() if not ln.startswith("- Occupancy threshold")]
            at = next((k for k, ln in enumerate(lines) if ln.startswith("- Final validation")), len(lines) - 1) + 1
            lines.insert(at, f"- Occupancy threshold {cal.threshold:.2f} for reconstruction (the best volumetric IoU, "
                             f"{cal.iou[cal.threshold]:.3f}, on {cal.views} partial views of each of the "
                             f"{len(cal.instances)} validation instances; 0.5 gives {cal.iou.get(0.5, float('nan')):.3f}; "
                             f"`vil-app mimo calibrate --category {f.category} --variant {f.variant} --write`)")
            atomic_write_text(card, "\n".join(lines) + "\n")
    return cal
