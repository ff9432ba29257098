"""``vil-app bench perception``: the perception stage against synthetic ground truth.

Demos: the bundled ones (``demos/*`` with ground truth) plus freshly generated ones (three per
task by default) whose seeds (``70000 + 100 * seed + k``) were never used in development. For
each: t_g error, wrist position / palm orientation error at the true grasp frame, mean
21-keypoint error over frames where the hand is seen, object mask IoU (median over frames),
roles, the source-relative-to-target pose at t_T, primitive reproduction RMSE and adaptation
error, runtime.

Where the source is a body of revolution (a bottle), its turn about its own axis cannot be seen
in any view and does not change the task (the hand's pose relative to the target is what a robot
reproduces): such a relation is also scored by the angle between the true and the perceived axis
(``rel_r_err_axis_deg``), as symmetric objects are in pose benchmarks. Both are reported; the
full rotation error stays the headline number.
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from vil_app.bench import BenchSuite
from vil_app.geometry.se3 import invert_T, make_T, rotation_angle_deg, rotvec_to_matrix
from vil_app.motion.vmp import ViaPoint

TASK_NAMES = ("pour_mug", "place_mug", "place_bottle", "pour_bottle")
TARGETS = {
    "t_g_err_frames": 2.0, "wrist_err_cm_median": 1.5, "palm_rot_err_deg_median": 15.0, "mask_iou_median": 0.85,
    "rel_t_err_cm": 1.5, "rel_r_err_deg": 10.0, "vmp_rmse_mm": 5.0, "vmp_adapt_err_mm": 1.0, "runtime_90_s": 60.0,
}


def evaluate(demo_dir: Path, dem: Any) -> dict[str, Any]:
    """Compare a Demonstration with the demo's ground truth (synthetic demos only)."""
    from vil_app.demo.ground_truth import GT_DIR, load_ground_truth

    gt = load_ground_truth(demo_dir)
    with np.load(Path(demo_dir) / GT_DIR / "seg.npz") as z:
        seg = np.asarray(z["seg"])
    tg = gt.t_grasp
    out: dict[str, Any] = {"demo": Path(demo_dir).name, "n_frames": dem.n_frames, "t_g": dem.t_g, "t_g_gt": tg,
                           "t_T": dem.t_T, "t_T_gt": gt.t_release}
    out["t_g_err_frames"] = abs(dem.t_g - tg)
    out["t_T_err_frames"] = abs(dem.t_T - gt.t_release)
    out["wrist_err_cm"] = float(np.linalg.norm(dem.T_world_wrist[tg, :3, 3] - gt.T_world_wrist[tg, :3, 3]) * 100)
    out["palm_pos_err_cm"] = float(np.linalg.norm(dem.T_world_palm[tg, :3, 3] - gt.T_world_palm[tg, :3, 3]) * 100)
    out["palm_rot_err_deg"] = float(rotation_angle_deg(dem.T_world_palm[tg, :3, :3], gt.T_world_palm[tg, :3, :3]))
    hand_px = (seg == 4).reshape(len(seg), -1).sum(1)
    vis = dem.hand_observed & (hand_px > 30)
    kp_err = np.linalg.norm(dem.keypoints - gt.keypoints_world, axis=-1).mean(-1)
    out["keypoint_err_cm_mean"] = float(kp_err[vis].mean() * 100) if vis.any() else float("nan")
    out["hand_observed_frames"] = int(dem.hand_observed.sum())

    def ious(masks: np.ndarray, gid: int) -> np.ndarray:
        g = seg == gid
        inter = (masks & g).reshape(len(g), -1).sum(1)
        union = (masks | g).reshape(len(g), -1).sum(1)
        present = g.reshape(len(g), -1).sum(1) >= 20
        return (inter / np.maximum(union, 1))[present]

    iou_s, iou_t = ious(dem.source_masks, 2), ious(dem.target_masks, 3)
    swapped_s, swapped_t = ious(dem.source_masks, 3), ious(dem.target_masks, 2)
    out["roles_correct"] = bool(np.median(iou_s) + np.median(iou_t) > np.median(swapped_s) + np.median(swapped_t))
    out["mask_iou_source"] = float(np.median(iou_s))
    out["mask_iou_target"] = float(np.median(iou_t))
    out["mask_iou_median"] = float(np.median(np.concatenate([iou_s, iou_t])))
    # source relative to target at t_T: the estimated motions applied to the true poses at t_g
    tT = dem.t_T
    src_est = dem.source_motion @ gt.T_world_source[dem.t_g]
    tgt_motion = dem.T_world_target[tT] @ invert_T(dem.T_world_target[dem.t_g])
    tgt_est = tgt_motion @ gt.T_world_target[dem.t_g]
    rel_est = invert_T(tgt_est) @ src_est
    rel_gt = invert_T(gt.T_world_target[tT]) @ gt.T_world_source[tT]
    out["rel_t_err_cm"] = float(np.linalg.norm(rel_est[:3, 3] - rel_gt[:3, 3]) * 100)
    out["rel_r_err_deg"] = float(rotation_angle_deg(rel_est[:3, :3], rel_gt[:3, :3]))
    axis = revolution_axis(gt.source.mesh)
    out["source_revolution"] = axis is not None
    if axis is not None:
        c = float(np.clip((rel_est[:3, :3] @ axis) @ (rel_gt[:3, :3] @ axis), -1.0, 1.0))
        out["rel_r_err_axis_deg"] = float(np.degrees(np.arccos(c)))
    else:
        out["rel_r_err_axis_deg"] = out["rel_r_err_deg"]
    # movement primitive: reproduction of the perceived palm trajectory, adaptation
    roll = dem.vmp.rollout(dem.n_frames)
    ok = dem.hand_observed
    out["vmp_rmse_mm"] = float(np.sqrt((np.linalg.norm(roll[ok, :3, 3] - dem.T_world_palm[ok, :3, 3], axis=1) ** 2).mean()) * 1000)
    out["vmp_rmse_vs_gt_mm"] = float(np.sqrt((np.linalg.norm(roll[:, :3, 3] - gt.T_world_palm[:, :3, 3], axis=1) ** 2).mean()) * 1000)
    rng = np.random.default_rng(0)
    start = dem.vmp.start @ make_T(rotvec_to_matrix(rng.normal(0, 0.2, 3)), rng.normal(0, 0.05, 3))
    goal = dem.vmp.goal @ make_T(rotvec_to_matrix(rng.normal(0, 0.2, 3)), rng.normal(0, 0.05, 3))
    via = gt.T_world_palm[tg] @ make_T(rotvec_to_matrix(rng.normal(0, 0.1, 3)), rng.normal(0, 0.03, 3))
    xg = dem.grasp_phase
    ad = dem.vmp.adapt(start=start, goal=goal, via_points=[ViaPoint(xg, via)])
    Y = ad.rollout(np.array([1.0, xg, 0.0]))
    errs = [np.linalg.norm(Y[k, :3, 3] - M[:3, 3]) for k, M in enumerate((start, via, goal))]
    rerr = [rotation_angle_deg(Y[k, :3, :3], M[:3, :3]) for k, M in enumerate((start, via, goal))]
    out["vmp_adapt_err_mm"] = float(max(errs) * 1000)
    out["vmp_adapt_rot_err_deg"] = float(max(rerr))
    out["runtime_s"] = float(dem.timings.get("total_s", float("nan")))
    out["runtime_90_s"] = out["runtime_s"] / dem.n_frames * 90.0
    return out


def revolution_axis(mesh: Any, tol_m: float = 5e-4) -> np.ndarray | None:
    """The mesh frame's z axis where the mesh is a body of revolution about it (points of its
    surface turned about z by a few angles stay on it within ``tol_m``), else None."""
    import open3d as o3d

    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(np.asarray(mesh.vertices, np.float32), np.asarray(mesh.faces, np.uint32))
    pts = np.asarray(mesh.sample(400, seed=0))
    for a in (0.37, 1.3, 2.9):
        q = (pts @ rotvec_to_matrix([0.0, 0.0, a]).T).astype(np.float32)
        d = scene.compute_distance(o3d.core.Tensor(q)).numpy()
        if np.quantile(d, 0.99) > tol_m:
            return None
    return np.array([0.0, 0.0, 1.0])


def _within(r: dict[str, Any], key: str) -> bool:
    return r["rel_t_err_cm"] <= TARGETS["rel_t_err_cm"] and r[key] <= TARGETS["rel_r_err_deg"]


def run_one(demo_dir: Path) -> dict[str, Any]:
    from vil_app.demo.format import load_demo
    from vil_app.perception.stage import perceive

    t0 = time.perf_counter()
    dem = perceive(load_demo(demo_dir))
    res = evaluate(demo_dir, dem)
    res["wall_s"] = time.perf_counter() - t0
    return res


def run(out_dir: Path, quick: bool, seed: int, trials: int = 3) -> dict[str, Any]:
    from rich.console import Console
    from rich.table import Table

    from vil_app.demo.ground_truth import has_ground_truth
    from vil_app.demo.synth import SynthConfig, generate_demo
    from vil_app.errors import VilError
    from vil_app.paths import REPO_ROOT

    rows: list[dict[str, Any]] = []
    bundled = [] if quick else sorted(p for p in (REPO_ROOT / "demos").glob("*") if p.is_dir() and has_ground_truth(p))
    with tempfile.TemporaryDirectory(prefix="vil-bench-perception-") as tmp:
        fresh: list[tuple[Path, str]] = []
        per_task = 1 if quick else max(1, trials)
        tasks = TASK_NAMES[:1] if quick else TASK_NAMES
        k = 0
        for task in tasks:
            for j in range(per_task):
                s = 70000 + 100 * seed + k
                k += 1
                d = Path(tmp) / f"{task}_{s}"
                generate_demo(SynthConfig(task=task, seed=s, rrd=False, speed=1.6 if quick else 1.0), d)
                fresh.append((d, f"fresh seed {s}"))
        for d, kind in [(p, "bundled") for p in bundled] + fresh:
            try:
                r = run_one(d)
                r["kind"] = kind
            except VilError as e:
                r = {"demo": d.name, "kind": kind, "error": str(e)}
            rows.append(r)
            print(_line(r), flush=True)
    ok = [r for r in rows if "error" not in r]
    summary: dict[str, Any] = {"n_demos": len(rows), "n_failed": len(rows) - len(ok)}
    if ok:
        summary.update({
            "t_g_err_frames_max": float(max(r["t_g_err_frames"] for r in ok)),
            "wrist_err_cm_median": float(np.median([r["wrist_err_cm"] for r in ok])),
            "palm_rot_err_deg_median": float(np.median([r["palm_rot_err_deg"] for r in ok])),
            "keypoint_err_cm_mean": float(np.mean([r["keypoint_err_cm_mean"] for r in ok])),
            "mask_iou_median": float(np.median([r["mask_iou_median"] for r in ok])),
            "roles_correct": f"{sum(r['roles_correct'] for r in ok)}/{len(ok)}",
            "rel_t_err_cm_median": float(np.median([r["rel_t_err_cm"] for r in ok])),
            "rel_t_err_cm_max": float(max(r["rel_t_err_cm"] for r in ok)),
            "rel_r_err_deg_median": float(np.median([r["rel_r_err_deg"] for r in ok])),
            "rel_r_err_deg_max": float(max(r["rel_r_err_deg"] for r in ok)),
            "rel_within": f"{sum(_within(r, 'rel_r_err_deg') for r in ok)}/{len(ok)}",
            "rel_within_up_to_spin": f"{sum(_within(r, 'rel_r_err_axis_deg') for r in ok)}/{len(ok)}",
            "vmp_rmse_mm_max": float(max(r["vmp_rmse_mm"] for r in ok)),
            "vmp_adapt_err_mm_max": float(max(r["vmp_adapt_err_mm"] for r in ok)),
            "runtime_90_s_max": float(max(r["runtime_90_s"] for r in ok)),
        })
    table = Table(title="perception vs ground truth")
    cols = ["demo", "kind", "t_g err", "wrist cm", "palm deg", "kp cm", "IoU", "roles", "rel cm", "rel deg",
            "rel axis deg", "vmp mm", "adapt mm", "s/90fr"]
    for c in cols:
        table.add_column(c)
    for r in rows:
        if "error" in r:
            table.add_row(r["demo"], r["kind"], "error: " + r["error"][:60], *[""] * (len(cols) - 3))
            continue
        table.add_row(r["demo"], r["kind"], str(r["t_g_err_frames"]), f"{r['wrist_err_cm']:.2f}", f"{r['palm_rot_err_deg']:.1f}",
                      f"{r['keypoint_err_cm_mean']:.2f}", f"{r['mask_iou_median']:.3f}", "yes" if r["roles_correct"] else "NO",
                      f"{r['rel_t_err_cm']:.2f}", f"{r['rel_r_err_deg']:.1f}",
                      f"{r['rel_r_err_axis_deg']:.1f}" if r["source_revolution"] else "-", f"{r['vmp_rmse_mm']:.2f}",
                      f"{r['vmp_adapt_err_mm']:.1e}", f"{r['runtime_90_s']:.1f}")
    Console().print(table)
    Console().print(summary)
    return {"rows": rows, "summary": summary, "targets": TARGETS, "quick": quick, "seed": seed}


def _line(r: dict[str, Any]) -> str:
    if "error" in r:
        return f"{r['demo']}: error {r['error']}"
    return (f"{r['demo']}: t_g {r['t_g']} (gt {r['t_g_gt']}) wrist {r['wrist_err_cm']:.2f} cm palm {r['palm_rot_err_deg']:.1f} deg "
            f"kp {r['keypoint_err_cm_mean']:.2f} cm IoU {r['mask_iou_source']:.2f}/{r['mask_iou_target']:.2f} roles {r['roles_correct']} "
            f"rel {r['rel_t_err_cm']:.2f} cm {r['rel_r_err_deg']:.1f} deg vmp {r['vmp_rmse_mm']:.2f} mm "
            f"t {r['runtime_s']:.1f} s")


SUITE = BenchSuite("perception", "perception vs synthetic ground truth: t_g, hand pose, masks, relation, VMP, runtime", run)
