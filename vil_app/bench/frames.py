"""``vil-app bench frames``: how well the canonical object's frame is found on unseen instances
resting on a table, seen once (as at execution): MIMO completion, descriptor transfer and the
registration of ``mimo.transfer.register_starts``, with the scoring variants side by side
(``--quick``: the default scoring alone).

Errors are taken modulo each category's symmetry: the up axis only for the axisymmetric bowl
and bottle, the full rotation for the mug (its handle), the rotation modulo a half turn about
the up axis for the container; and the frame origin's distance on the table (xy)."""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path
from typing import Any

import numpy as np

from vil_app.bench import BenchSuite, print_table

CATEGORIES = ("mug", "bowl", "bottle", "container")
VARIANTS: dict[str, dict[str, float | bool]] = {  # RegistrationConfig overrides
    "observed + chamfer + free space (default)": {},
    "chamfer + free space": {"observed_weight": 0.0},
    "observed + chamfer": {"free_space_weight": 0.0},
    "default, scored before resting on the table": {"score_at_rest": False},
}
SYMMETRY = {"mug": "none", "bowl": "axis", "bottle": "axis", "container": "half_turn"}


def frame_error(T_est: np.ndarray, T_true: np.ndarray, symmetry: str) -> tuple[float, float]:
    """(rotation error in deg modulo the symmetry, xy origin error in m)."""
    from vil_app.geometry.se3 import rotation_angle_deg

    Re, Rt = T_est[:3, :3], T_true[:3, :3]
    if symmetry == "axis":
        rot = float(np.degrees(np.arccos(np.clip(Re[:, 2] @ Rt[:, 2], -1.0, 1.0))))
    elif symmetry == "half_turn":
        half = np.diag([-1.0, -1.0, 1.0])
        rot = float(min(rotation_angle_deg(Re, Rt), rotation_angle_deg(Re @ half, Rt)))
    else:
        rot = float(rotation_angle_deg(Re, Rt))
    return rot, float(np.linalg.norm(T_est[:2, 3] - T_true[:2, 3]))


def run(out_dir: Path, quick: bool, seed: int, trials: int = 10) -> dict[str, Any]:
    import torch
    import trimesh

    from vil_app.geometry.se3 import make_T
    from vil_app.grasping.inference import TransferConfig, transfer_object_frame
    from vil_app.mimo.dataset import render_partial_cloud
    from vil_app.mimo.field import complete_cloud, load_mimo
    from vil_app.mimo.transfer import RegistrationConfig, ViewEvidence
    from vil_app.objects import get_category

    torch.set_num_threads(1)
    cats = CATEGORIES[:1] if quick else CATEGORIES
    n = 2 if quick else trials
    # --quick is a smoke run: the default scoring only (the ablations cost 3 more registrations each)
    variants = dict(list(VARIANTS.items())[:1]) if quick else VARIANTS
    table_z = 0.75
    plane = np.array([0.0, 0.0, 1.0, -table_z])
    results: dict[str, Any] = {"instances": n, "seed": seed, "categories": {}}
    rows = []
    for cat_name in cats:
        cat = get_category(cat_name)
        field = load_mimo(cat_name, "mimo4")
        ref = np.asarray(trimesh.sample.sample_surface(cat.canonical().mesh, 1500, seed=seed)[0])
        per: dict[str, list] = {v: [] for v in variants}
        secs: dict[str, list] = {v: [] for v in variants}
        for i in range(n):
            rng = np.random.default_rng([seed, i])
            inst = cat.sample("test", i)
            yaw = float(rng.uniform(0.0, 2 * np.pi))
            R = np.array([[np.cos(yaw), -np.sin(yaw), 0.0], [np.sin(yaw), np.cos(yaw), 0.0], [0.0, 0.0, 1.0]])
            T_true = make_T(R, [0.6 + rng.uniform(-0.05, 0.05), rng.uniform(-0.1, 0.1), table_z - inst.mesh.bounds[0, 2]])
            # a head camera: in front of the object and above it, 30-60 deg down
            az, el = rng.uniform(-0.6, 0.6) + np.pi, np.radians(rng.uniform(30.0, 60.0))
            view = np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
            dist = float(rng.uniform(0.6, 0.9))
            partial = render_partial_cloud(inst.mesh, T_true, view, dist, 320, True, rng)
            centre = T_true[:3, :3] @ inst.mesh.bounds.mean(axis=0) + T_true[:3, 3]
            evidence = ViewEvidence(partial, centre + dist * view, plane)
            cloud = complete_cloud(field, partial, 2000, seed=i)
            for name, over in variants.items():
                reg = dataclasses.replace(RegistrationConfig(), **over)
                t0 = time.perf_counter()
                T = transfer_object_frame(field, ref, cloud, TransferConfig(seed=seed + i, registration=reg), evidence).T
                secs[name].append(time.perf_counter() - t0)
                per[name].append(frame_error(T, T_true, SYMMETRY[cat_name]))
        res_cat = {}
        for name in variants:
            e = np.array(per[name])
            res_cat[name] = {
                "median_rotation_deg": float(np.median(e[:, 0])), "within_20deg": float(np.mean(e[:, 0] < 20.0)),
                "median_xy_mm": float(1000 * np.median(e[:, 1])), "within_2cm": float(np.mean(e[:, 1] < 0.02)),
                "seconds": float(np.mean(secs[name])), "errors": e.tolist(),
            }
            r = res_cat[name]
            rows.append((cat_name, name, f"{r['median_rotation_deg']:.1f}", f"{r['within_20deg']:.2f}",
                         f"{r['median_xy_mm']:.0f}", f"{r['within_2cm']:.2f}", f"{r['seconds']:.1f}"))
        results["categories"][cat_name] = res_cat
    print_table(f"Object frames on {n} unseen resting instances per category, one noisy view",
                ("category", "scoring", "median rot (deg)", "< 20 deg", "median xy (mm)", "< 2 cm", "s / object"), rows)
    return results


SUITE = BenchSuite("frames", "canonical object frames found on unseen resting instances from one view", run)
