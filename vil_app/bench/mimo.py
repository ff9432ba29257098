"""``vil-app bench mimo``: every shipped MIMO variant side by side, on the ``test`` and ``ood``
splits, each instance seen in one noisy partial view in an arbitrary SO(3) pose.

Metrics: reconstruction volumetric IoU and Chamfer-L1 (mm); keypoint correspondence by nearest
descriptor (mm; for rotationally symmetric categories measured in (radius, height), yaw ignored),
searched among the reconstruction's surface points plus 4000 points of its padded box
(``corr_mm``) and among the surface points only (``corr_surface_mm``);
descriptor equivariance; pose transfer of a semantic grasp (success within 1.5 cm and 15 deg,
yaw-symmetric for bottles) and its time; query points per second.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import numpy as np

from vil_app.bench import BenchSuite

CATEGORIES = ("mug", "bowl", "bottle", "container")
VARIANTS = ("ndf", "mimo3", "mimo4")
TRANSFER_CATEGORIES = ("mug", "bottle")
POS_TOL_M = 0.015
ANG_TOL_DEG = 15.0


def _scene(mesh):
    import open3d as o3d

    s = o3d.t.geometry.RaycastingScene(nthreads=1)
    s.add_triangles(o3d.core.Tensor(np.asarray(mesh.vertices, dtype=np.float32)),
                    o3d.core.Tensor(np.asarray(mesh.faces, dtype=np.uint32)))
    return s


def iou_chamfer(gt, recon, rng: np.random.Generator, n: int = 30000) -> tuple[float, float]:
    """Volumetric IoU (uniform samples in the joint bounding box) and Chamfer-L1 in mm."""
    import open3d as o3d
    import trimesh

    lo = np.minimum(gt.bounds[0], recon.bounds[0])
    hi = np.maximum(gt.bounds[1], recon.bounds[1])
    p = o3d.core.Tensor(rng.uniform(lo, hi, size=(n, 3)).astype(np.float32))
    sg, sr = _scene(gt), _scene(recon)
    a = sg.compute_occupancy(p, nsamples=3).numpy() > 0.5
    b = sr.compute_occupancy(p, nsamples=3).numpy() > 0.5
    iou = float((a & b).sum() / max((a | b).sum(), 1))
    pg = trimesh.sample.sample_surface(gt, 5000, seed=int(rng.integers(2**31)))[0].astype(np.float32)
    pr = trimesh.sample.sample_surface(recon, 5000, seed=int(rng.integers(2**31)))[0].astype(np.float32)
    d1 = sr.compute_distance(o3d.core.Tensor(pg)).numpy().mean()
    d2 = sg.compute_distance(o3d.core.Tensor(pr)).numpy().mean()
    return iou, float(0.5 * (d1 + d2) * 1000.0)


def keypoint_error_m(pred_world: np.ndarray, gt_canon: np.ndarray, T_world_obj: np.ndarray, symmetric: bool) -> float:
    from vil_app.geometry.se3 import apply_T, invert_T

    p = apply_T(invert_T(T_world_obj), pred_world[None])[0]
    if symmetric:
        return float(np.hypot(np.hypot(*p[:2]) - np.hypot(*gt_canon[:2]), p[2] - gt_canon[2]))
    return float(np.linalg.norm(p - gt_canon))


def pose_error(T_pred_world: np.ndarray, T_gt_canon: np.ndarray, T_world_obj: np.ndarray,
               symmetric: bool) -> tuple[float, float]:
    """Position (m) and rotation (deg) error; for symmetric objects the ground-truth pose is first
    turned about the object axis to the predicted azimuth."""
    from vil_app.geometry.se3 import invert_T, make_T, rotation_angle_deg, rotvec_to_matrix

    Tp = invert_T(T_world_obj) @ T_pred_world
    Tg = T_gt_canon
    if symmetric:
        best = None
        for phi in np.linspace(-np.pi, np.pi, 360, endpoint=False):
            Tr = make_T(rotvec_to_matrix(np.array([0.0, 0.0, phi]))) @ Tg
            e = (np.linalg.norm(Tp[:3, 3] - Tr[:3, 3]), float(rotation_angle_deg(Tp[:3, :3], Tr[:3, :3])))
            if best is None or e[0] / POS_TOL_M + e[1] / ANG_TOL_DEG < best[0] / POS_TOL_M + best[1] / ANG_TOL_DEG:
                best = e
        return float(best[0]), float(best[1])
    return float(np.linalg.norm(Tp[:3, 3] - Tg[:3, 3])), float(rotation_angle_deg(Tp[:3, :3], Tg[:3, :3]))


def equivariance(field, points: np.ndarray, rng: np.random.Generator) -> float:
    from vil_app.geometry.se3 import random_rotation

    R = random_rotation(rng)
    t = rng.normal(size=3) * 0.2
    q = points[rng.choice(len(points), 256)] + rng.normal(size=(256, 3)) * 0.02
    d0 = field.point_descriptors(field.encode(points), q)
    d1 = field.point_descriptors(field.encode(points @ R.T + t), q @ R.T + t)
    return float(np.linalg.norm(d1 - d0) / np.linalg.norm(d0))


def query_speed(field, points: np.ndarray) -> dict[str, float]:
    lat = field.encode(points)
    q = np.random.default_rng(0).uniform(-0.1, 0.1, size=(50000, 3)) + lat.centre
    t = time.perf_counter()
    field.occupancy(lat, q)
    occ = len(q) / (time.perf_counter() - t)
    t = time.perf_counter()
    field.point_descriptors(lat, q[:20000])
    desc = 20000 / (time.perf_counter() - t)
    return {"occupancy_qps": occ, "descriptor_qps": desc}


def run(out_dir: Path, quick: bool, seed: int, trials: int = 8) -> dict[str, Any]:
    import torch
    import trimesh
    from rich.console import Console
    from rich.table import Table

    from vil_app.geometry.se3 import apply_T, make_T, random_rotation
    from vil_app.mimo.dataset import render_partial_cloud
    from vil_app.mimo.field import MiseConfig, available_weights, load_mimo
    from vil_app.mimo.semantics import SYMMETRIC, semantic_grasp
    from vil_app.mimo.transfer import box_queries, transfer_pose
    from vil_app.objects import get_category

    torch.set_num_threads(1)
    n_inst = 1 if quick else trials
    shipped = set(available_weights())
    cats = [c for c in CATEGORIES if any((c, v) in shipped for v in VARIANTS)]
    if quick:
        cats = cats[:1]
    mise = MiseConfig()
    results: dict[str, Any] = {"settings": {"instances_per_split": n_inst, "seed": seed, "quick": quick,
                                            "mise": {"resolution_0": mise.resolution_0, "upsampling_steps": mise.upsampling_steps,
                                                     "threshold": mise.threshold or "each model's calibrated one"},
                                            "pos_tol_m": POS_TOL_M, "ang_tol_deg": ANG_TOL_DEG},
                               "per_category": {}}
    X = box_queries(np.array([0.02, 0.02, 0.03]), 100, seed)
    for cat_name in cats:
        cat = get_category(cat_name)
        ref = cat.canonical()
        ref_pts = trimesh.sample.sample_surface(ref.mesh, 1500, seed=seed)[0]
        kp_names = sorted(ref.keypoints)
        kp_ref = np.stack([ref.keypoints[k] for k in kp_names])
        sym = cat_name in SYMMETRIC
        fields = {v: load_mimo(cat_name, v) for v in VARIANTS if (cat_name, v) in shipped}
        ref_desc = {v: f.point_descriptors(f.encode(ref_pts), kp_ref) for v, f in fields.items()}
        acc: dict[str, dict[str, list]] = {v: {} for v in fields}
        for split in ("test", "ood"):
            for i in range(n_inst):
                rng = np.random.default_rng([seed, i, ("test", "ood").index(split), CATEGORIES.index(cat_name)])
                inst = cat.sample(split, i)
                T_wo = make_T(random_rotation(rng), np.array([0.5, 0.0, 0.4]) + rng.uniform(-0.1, 0.1, 3))
                gt_world = inst.mesh.copy().apply_transform(T_wo)
                partial = np.zeros((0, 3))
                while len(partial) < 64:
                    partial = render_partial_cloud(inst.mesh, T_wo, rng.normal(size=3), float(rng.uniform(0.6, 0.9)),
                                                   320, True, rng)
                for v, f in fields.items():
                    a = acc[v]
                    t0 = time.perf_counter()
                    recon = f.reconstruct(partial, mise)
                    t_rec = time.perf_counter() - t0
                    iou, cd = iou_chamfer(gt_world, recon, rng)
                    a.setdefault(f"iou_{split}", []).append(iou)
                    a.setdefault(f"chamfer_mm_{split}", []).append(cd)
                    a.setdefault("watertight", []).append(bool(recon.is_watertight))
                    a.setdefault("reconstruct_s", []).append(t_rec)
                    if split != "test":
                        continue
                    P_r = trimesh.sample.sample_surface(recon, 1500, seed=seed + i)[0]
                    lat = f.encode(P_r)
                    lo, hi = recon.bounds
                    cand = np.concatenate([P_r, rng.uniform(lo - 0.01, hi + 0.01, size=(4000, 3))])
                    dc = f.point_descriptors(lat, cand)
                    for k, name in enumerate(kp_names):
                        j = int(np.argmin(np.abs(dc - ref_desc[v][k][None]).sum(axis=1)))
                        e = keypoint_error_m(cand[j], np.asarray(inst.keypoints[name]), T_wo, sym)
                        a.setdefault("corr_mm", []).append(e * 1000.0)
                        # keypoints lie on the surface: the same search among the surface points only
                        j = int(np.argmin(np.abs(dc[: len(P_r)] - ref_desc[v][k][None]).sum(axis=1)))
                        e = keypoint_error_m(cand[j], np.asarray(inst.keypoints[name]), T_wo, sym)
                        a.setdefault("corr_surface_mm", []).append(e * 1000.0)
                    # diagnostic upper bound: the same with the instance's complete true surface
                    full = apply_T(T_wo, trimesh.sample.sample_surface(inst.mesh, 1500, seed=seed + i)[0])
                    lat_f = f.encode(full)
                    cand_f = np.concatenate([full, rng.uniform(full.min(0) - 0.01, full.max(0) + 0.01, size=(4000, 3))])
                    dcf = f.point_descriptors(lat_f, cand_f)
                    for k, name in enumerate(kp_names):
                        j = int(np.argmin(np.abs(dcf - ref_desc[v][k][None]).sum(axis=1)))
                        e = keypoint_error_m(cand_f[j], np.asarray(inst.keypoints[name]), T_wo, sym)
                        a.setdefault("corr_full_mm", []).append(e * 1000.0)
                    if cat_name in TRANSFER_CATEGORIES:
                        rf = transfer_pose(f, ref_pts, semantic_grasp(ref), X, full, n_starts=10, iters=60, seed=seed + i)
                        pe, ae = pose_error(rf.T, semantic_grasp(inst), T_wo, sym)
                        a.setdefault("transfer_full_success", []).append(pe < POS_TOL_M and ae < ANG_TOL_DEG)
                        a.setdefault("transfer_full_pos_mm", []).append(pe * 1000.0)
                        res = transfer_pose(f, ref_pts, semantic_grasp(ref), X, P_r, n_starts=10, iters=60,
                                            seed=seed + i)
                        pe, ae = pose_error(res.T, semantic_grasp(inst), T_wo, sym)
                        a.setdefault("transfer_pos_mm", []).append(pe * 1000.0)
                        a.setdefault("transfer_ang_deg", []).append(ae)
                        a.setdefault("transfer_success", []).append(pe < POS_TOL_M and ae < ANG_TOL_DEG)
                        a.setdefault("transfer_s", []).append(res.seconds)
                        a.setdefault("transfer_total_s", []).append(res.seconds + t_rec)
        out_cat: dict[str, Any] = {}
        for v, f in fields.items():
            a = acc[v]
            summary = {k: float(np.mean(vals)) for k, vals in a.items()}
            summary["n"] = {k: len(vals) for k, vals in a.items()}
            summary["equivariance_rel"] = equivariance(f, ref_pts, np.random.default_rng(seed))
            summary.update(query_speed(f, ref_pts))
            summary["descriptor_dim"] = f.descriptor_dim
            summary["train_time_s"] = f.meta.get("train_time_s")
            summary["occupancy_threshold"] = f.threshold if mise.threshold is None else mise.threshold
            out_cat[v] = summary
        results["per_category"][cat_name] = out_cat

    table = Table(title="MIMO benchmark (one noisy partial view, arbitrary SO(3) pose)")
    for col in ("category", "variant", "IoU test", "IoU ood", "CD-L1 test mm", "CD-L1 ood mm", "corr mm",
                "corr surf mm", "transfer succ", "transfer s", "equiv", "occ q/s"):
        table.add_column(col)
    fmt = lambda d, k, s="{:.3f}": s.format(d[k]) if k in d and d[k] is not None else "-"
    for c, per in results["per_category"].items():
        for v, d in per.items():
            table.add_row(c, v, fmt(d, "iou_test"), fmt(d, "iou_ood"), fmt(d, "chamfer_mm_test", "{:.1f}"),
                          fmt(d, "chamfer_mm_ood", "{:.1f}"), fmt(d, "corr_mm", "{:.1f}"),
                          fmt(d, "corr_surface_mm", "{:.1f}"), fmt(d, "transfer_success", "{:.2f}"), fmt(d, "transfer_total_s", "{:.2f}"),
                          fmt(d, "equivariance_rel", "{:.1e}"), fmt(d, "occupancy_qps", "{:.0f}"))
    Console().print(table)
    from vil_app.io import atomic_write_text

    atomic_write_text(Path(out_dir) / "mimo.md", markdown_table(results))
    return results


def markdown_table(results: dict[str, Any]) -> str:
    rows = ["| category | variant | IoU test | IoU ood | Chamfer-L1 test (mm) | Chamfer-L1 ood (mm) | "
            "keypoint corr. (mm) | corr. on the surface (mm) | transfer success | transfer pos / ang err | time per transfer (s, incl. recon) | "
            "equivariance (rel.) | occupancy q/s | descriptor q/s | corr. full cloud (mm) | transfer success full cloud |",
            "|" + "---|" * 16]
    for c, per in results["per_category"].items():
        for v, d in per.items():
            g = lambda k, s="{:.3f}": s.format(d[k]) if d.get(k) is not None else "-"
            err = (f"{d['transfer_pos_mm']:.0f} mm / {d['transfer_ang_deg']:.0f} deg" if "transfer_pos_mm" in d else "-")
            rows.append(f"| {c} | {v} | {g('iou_test')} | {g('iou_ood')} | {g('chamfer_mm_test', '{:.1f}')} | "
                        f"{g('chamfer_mm_ood', '{:.1f}')} | {g('corr_mm', '{:.1f}')} | {g('corr_surface_mm', '{:.1f}')} | "
                        f"{g('transfer_success', '{:.2f}')} | "
                        f"{err} | {g('transfer_total_s', '{:.2f}')} | {g('equivariance_rel', '{:.1e}')} | "
                        f"{g('occupancy_qps', '{:.0f}')} | {g('descriptor_qps', '{:.0f}')} | "
                        f"{g('corr_full_mm', '{:.1f}')} | {g('transfer_full_success', '{:.2f}')} |")
    return "\n".join(rows) + "\n"


SUITE = BenchSuite("mimo", "MIMO variants: reconstruction, correspondence, equivariance, pose transfer, speed", run)
