"""``vil-app bench learn``: the learn pipeline on a bundled demo.

1. wall time of ``vil-app learn DEMO --force`` (cold: every stage computed) and of the same
   command again (every stage cached), each in a fresh process; peak memory = the largest
   resident set of that process and its trial workers (``RUSAGE_CHILDREN``);
2. determinism: a second cold run into another directory gives bit-identical GMM parameters;
3. GMM quality: ``trials`` grasps sampled from the learned GMM (canonical frame), spread over
   unseen ``test`` instances of the source category (full-view clouds in their canonical pose),
   transferred to each instance with MIMO (``grasping.inference.transfer_grasps`` with
   execution's ``transfer_config``: the object frame found by descriptors and registration, the
   grasps riding on it as ``vil-app execute`` transfers them), then SAPIEN grasp trials
   (success rate) and task relevance: the semantic part (``part_labels``) under the grasp centre
   equals the part the demonstrator grasped (from the synthetic demo's ground truth).

``quick``: a small synthetic demo and tiny pipeline settings (a smoke run for tests).
"""

from __future__ import annotations

import resource
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from vil_app.bench import BenchSuite

TARGETS = {"cold_s": 600.0, "cached_s": 60.0, "grasp_success": 0.90, "task_relevance": 0.90}
QUICK_SET = [
    "candidates.n_candidates=40", "discriminate.top_k=12", "discriminate.n_starts=4", "discriminate.iters=20",
    "discriminate.n_perturb=2", "discriminate.n_closing_queries=32", "placement.n_starts=2", "placement.iters=10",
    "placement.n_queries=64", "sim.record_trials=1", "sim.max_rearrange=4",
    "reconstruction.mise.resolution_0=8", "reconstruction.n_points=500", "gmm.k_max=2", "gmm.n_init=2",
]


def _run_learn(demo: Path, out: Path, extra: list[str]) -> dict[str, Any]:
    """One ``vil-app learn`` in a fresh process: wall time, peak RSS (MiB), exit code."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
    t0 = time.perf_counter()
    p = subprocess.run([sys.executable, "-m", "vil_app.cli", "learn", str(demo), "--out", str(out), *extra],
                       capture_output=True, text=True)
    wall = time.perf_counter() - t0
    peak = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
    return {"wall_s": round(wall, 1), "peak_rss_mib": round(max(peak, before) / 1024, 1), "rc": p.returncode,
            "stderr_tail": p.stderr[-2000:], "stdout_tail": p.stdout[-3000:]}


def closest_surface_points(mesh: Any, points: np.ndarray) -> np.ndarray:
    """The closest point on ``mesh`` to each of ``points`` (N, 3) (Open3D BVH)."""
    import open3d as o3d

    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(np.asarray(mesh.vertices, np.float32)),
                        o3d.core.Tensor(np.asarray(mesh.faces, np.uint32)))
    q = o3d.core.Tensor(np.asarray(points, np.float32).reshape(-1, 3))
    return scene.compute_closest_points(q)["points"].numpy().astype(np.float64)


def demo_part(demo_dir: Path) -> str:
    """The semantic part of the source that the demonstrator grasped (ground truth: the part
    under the surface point closest to the true palm centre)."""
    from vil_app.demo.ground_truth import load_ground_truth
    from vil_app.objects import get_category

    gt = load_ground_truth(demo_dir)
    obj = get_category(gt.source.category).sample(gt.source.split, gt.source.index)
    return str(obj.part_labels(closest_surface_points(obj.mesh, gt.T_obj_palm[:3, 3][None]))[0])


def grasp_parts(obj: Any, poses: np.ndarray, hand: Any) -> np.ndarray:
    """Part label of the object surface point closest to each grasp's centre."""
    c = np.einsum("nij,j->ni", poses[:, :3, :3], np.asarray(hand.grasp_centre_nominal)) + poses[:, :3, 3]
    return obj.part_labels(closest_surface_points(obj.mesh, c))


def gmm_quality(skill_dir: Path, demo_dir: Path, n_grasps: int, n_instances: int, seed: int, workers: int,
                weights_dir: str = "") -> dict[str, Any]:
    """Sample, transfer to ``test`` instances, simulate, check parts (module docstring, 3)."""
    import dataclasses

    import trimesh

    from vil_app.grasping.hand_model import load_hand
    from vil_app.grasping.inference import transfer_grasps
    from vil_app.mimo.field import load_field_file
    from vil_app.objects import get_category
    from vil_app.pipeline.execute_config import ExecuteConfig, transfer_config
    from vil_app.pipeline.learn import LearnConfig, mimo_weight_file
    from vil_app.pipeline.skill import Skill
    from vil_app.sim.grasp_trial import run_grasp_trials

    sk = Skill.load(skill_dir)
    cfg = LearnConfig(mimo_variant=sk.mimo_variant, mimo_weights_dir=weights_dir)
    field = load_field_file(mimo_weight_file(cfg, sk.source_category))
    trial_cfg = dataclasses.replace(cfg.sim.grasp, side=sk.hand_side)
    hand = load_hand(side=sk.hand_side, thumb_preshape=trial_cfg.preshape_thumb)  # type: ignore[arg-type]
    want = demo_part(demo_dir)
    rng = np.random.default_rng(seed)
    samples = sk.sample_grasps(n_grasps, rng)
    cat = get_category(sk.source_category)
    per = np.array_split(np.arange(n_grasps), n_instances)
    tcfg = transfer_config(ExecuteConfig(), seed)  # as vil-app execute transfers (seeded per instance)
    rows = []
    succ, rel = [], []
    t0 = time.perf_counter()
    canon = cat.canonical()
    canon_ok = [r.success for r in run_grasp_trials(canon, samples, trial_cfg, seed=seed, workers=workers)]
    for k, idx in enumerate(per):
        obj = cat.sample("test", k)
        pts, _ = trimesh.sample.sample_surface(obj.mesh, len(sk.canonical_cloud), seed=seed + k)
        tg = transfer_grasps(field, sk.canonical_cloud, samples[idx], sk.hand_query_points, np.asarray(pts),
                             dataclasses.replace(tcfg, seed=seed + k))
        T = tg.T_world_hand
        ok = [r.success for r in run_grasp_trials(obj, T, trial_cfg, seed=seed + k, workers=workers)]
        parts = grasp_parts(obj, T, hand)
        succ += ok
        rel += list(parts == want)
        rows.append({"instance": obj.name, "grasps": len(idx), "success": float(np.mean(ok)),
                     "relevant": float(np.mean(parts == want)), "parts": {str(a): int(b) for a, b in zip(*np.unique(parts, return_counts=True))}})
    return {"demo_part": want, "grasps": n_grasps, "instances": n_instances,
            "grasp_success": float(np.mean(succ)), "task_relevance": float(np.mean(rel)),
            "success_and_relevant": float(np.mean(np.array(succ) & np.array(rel))),
            "canonical_success_untransferred": float(np.mean(canon_ok)), "per_instance": rows,
            "transfer": {k: v for k, v in dataclasses.asdict(tcfg).items() if k != "seed"},
            "seconds": round(time.perf_counter() - t0, 1)}


def run(out_dir: Path, quick: bool, seed: int, trials: int = 100) -> dict[str, Any]:
    from rich.console import Console
    from rich.table import Table

    from vil_app.errors import VilError
    from vil_app.grasping.rgmm import RGMM
    from vil_app.paths import REPO_ROOT

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    if quick:
        from vil_app.demo.synth import SynthConfig, generate_demo

        demo = generate_demo(SynthConfig(task="pour_mug", seed=1, resolution="320x288", speed=3.0, rrd=False),
                             out_dir / "demo_quick").path
        extra = [x for o in QUICK_SET for x in ("--set", o)]
        n_grasps, n_inst = min(trials, 8), 2
    else:
        demo = REPO_ROOT / "demos" / "pour_mug"
        extra = []
        n_grasps, n_inst = trials, 5
    extra += ["--seed", str(seed)]
    skill = out_dir / "skill_pour_mug"
    cold = _run_learn(demo, skill, [*extra, "--force"])
    if cold["rc"] != 0:
        raise VilError(f"vil-app learn failed (exit {cold['rc']}): {cold['stderr_tail']}")
    cached = _run_learn(demo, skill, extra)
    second = _run_learn(demo, out_dir / "skill_pour_mug_again", [*extra, "--force"])
    a, b = RGMM.load(skill / "gmm.npz"), RGMM.load(out_dir / "skill_pour_mug_again" / "gmm.npz")
    identical = all(np.array_equal(getattr(a, k), getattr(b, k)) for k in ("weights", "means", "covariances"))
    q = gmm_quality(skill, demo, n_grasps, n_inst, seed, workers=2)
    res = {"demo": str(demo), "quick": quick, "seed": seed, "cold": cold, "cached": cached, "second_cold": second,
           "gmm_bit_identical": identical, "gmm_components": a.n_components, "gmm_samples": a.n_samples, "quality": q,
           "targets": TARGETS}
    t = Table(title=f"bench learn ({'quick' if quick else demo.name})")
    t.add_column("measure")
    t.add_column("value", justify="right")
    t.add_column("target", justify="right")
    t.add_row("cold wall time (s)", f"{cold['wall_s']:.1f}", f"< {TARGETS['cold_s']:.0f}")
    t.add_row("cached wall time (s)", f"{cached['wall_s']:.1f}", f"< {TARGETS['cached_s']:.0f}")
    t.add_row("peak memory (MiB)", f"{max(cold['peak_rss_mib'], cached['peak_rss_mib']):.0f}", "")
    t.add_row("GMM bit-identical (2 cold runs)", str(identical), "True")
    t.add_row("GMM components / grasps", f"{a.n_components} / {a.n_samples}", "")
    t.add_row(f"grasp success ({n_grasps} GMM grasps, {n_inst} test instances)", f"{q['grasp_success']:.2f}",
              f">= {TARGETS['grasp_success']:.2f}")
    t.add_row(f"task relevance (part '{q['demo_part']}')", f"{q['task_relevance']:.2f}", f">= {TARGETS['task_relevance']:.2f}")
    t.add_row("canonical success, untransferred", f"{q['canonical_success_untransferred']:.2f}", "")
    Console().print(t)
    return res


SUITE = BenchSuite("learn", "vil-app learn: cold / cached wall time, peak memory, determinism, GMM grasp quality", run)
