"""``vil-app bench sim``: grasp-trial speed, grasp-label sanity on the canonical mug, the
reference grasps of mug and bottle under jitter (floating and on a table), IK reachability over
table-top grasp poses and the FK/IK round trip."""

from __future__ import annotations

import os
import time
from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np

from vil_app.bench import BenchSuite, print_table


def _cylinder():  # type: ignore[no-untyped-def]
    import trimesh

    from vil_app.objects.base import ObjectInstance

    mesh = trimesh.creation.cylinder(radius=0.03, height=0.15, sections=32)
    mesh.apply_translation([0, 0, 0.075])
    return ObjectInstance("cylinder", "cylinder_r30", mesh, {})


def _jitter(T: np.ndarray, rng: np.random.Generator, n: int, trans: float = 0.004, rot_deg: float = 4.0) -> np.ndarray:
    from vil_app.geometry.se3 import make_T, rotvec_to_matrix

    out = []
    for _ in range(n):
        dR = rotvec_to_matrix(rng.normal(size=3) * np.radians(rot_deg) / np.sqrt(3))
        out.append(T @ make_T(dR, rng.normal(size=3) * trans / np.sqrt(3)))
    return np.stack(out)


def table_grasp_grid(quick: bool) -> list[np.ndarray]:
    """Right-hand grasp poses over the table in front of the robot (base frame), table top at
    0.75 m: top-down with the fingers pointing right, forward-right, forward and forward-left,
    and side grasps approaching forwards (four variants)."""
    from vil_app.geometry.se3 import make_T, rotvec_to_matrix

    xs = np.linspace(0.45, 0.7, 2 if quick else 4)
    ys = np.linspace(-0.35, 0.05, 2 if quick else 4)
    zs = [0.8, 0.9] if not quick else [0.85]
    top = np.column_stack([[1, 0, 0], [0, -1, 0], [0, 0, -1.0]])
    side = np.column_stack([[0, 0, -1.0], [0, 1.0, 0], [1.0, 0, 0]])
    orients = [rotvec_to_matrix([0, 0, a]) @ top for a in np.radians([0, 45, 90, 135])]
    # side grasps approaching forwards (hand x down) turned 0 / -30 deg, and with the hand
    # flipped about the approach axis (hand x up) turned 0 / +30 deg
    flip = np.diag([-1.0, -1.0, 1.0])
    orients += [rotvec_to_matrix([0, 0, a]) @ side for a in np.radians([0, -30])]
    orients += [rotvec_to_matrix([0, 0, a]) @ side @ flip for a in np.radians([0, 30])]
    if quick:
        orients = orients[::3]
    return [make_T(R, [x, y, z]) for x in xs for y in ys for z in zs for R in orients]


def run(out_dir: Path, quick: bool = False, seed: int = 0, trials: int = 20) -> dict[str, Any]:

    from vil_app.geometry.se3 import make_T, rotation_angle_deg
    from vil_app.motion.ik import ArmKinematics
    from vil_app.sim.grasp_trial import GraspTrialWorld, run_grasp_trials

    rng = np.random.default_rng(seed)
    results: dict[str, Any] = {"quick": quick, "seed": seed}
    rows: list[tuple[str, str, str]] = []

    # -- trial speed ---------------------------------------------------------------------------
    if quick:
        obj = _cylinder()
        T_good = make_T(np.column_stack([[0, 0, -1.0], [0, 1.0, 0], [1.0, 0, 0]]), [0, 0, 0.07]) @ np.linalg.inv(make_T(t=[0, 0.02, 0.04]))
        n = 2
    else:
        from vil_app.objects import get_category
        from vil_app.sim.reference_grasps import mug_handle_grasp

        obj = get_category("mug").canonical()
        T_good = mug_handle_grasp(obj)
        n = trials
    world = GraspTrialWorld(obj)
    poses = _jitter(T_good, rng, n)
    walls, cpus = [], []
    t0 = time.perf_counter()
    for i, T in enumerate(poses):
        r = world.run(T, seed=i)
        walls.append(r.wall_time)
        cpus.append(r.cpu_time)
    seq_wall = time.perf_counter() - t0
    try:
        load = float(os.getloadavg()[0])
    except OSError:
        load = float("nan")
    results.update(
        trial_object=obj.name,
        trial_wall_s_mean=float(np.mean(walls)),
        trial_wall_s_max=float(np.max(walls)),
        trial_cpu_s_mean=float(np.mean(cpus)),
        trial_cpu_s_max=float(np.max(cpus)),
        load_average_1min=load,
    )
    rows.append(("grasp trial, one core: wall mean / max", f"{np.mean(walls):.2f} / {np.max(walls):.2f} s", "< 1.5 s"))
    rows.append(("grasp trial, one core: CPU mean / max", f"{np.mean(cpus):.2f} / {np.max(cpus):.2f} s", "< 1.5 s"))
    t0 = time.perf_counter()
    run_grasp_trials(obj, poses[:2], seed=seed, workers=2)
    start_wall = time.perf_counter() - t0
    t0 = time.perf_counter()
    batch = run_grasp_trials(obj, poses, seed=seed, workers=2)
    par_wall = time.perf_counter() - t0
    steady = (n - 2) / max(par_wall - start_wall, 1e-6) if n > 2 else float("nan")
    results.update(
        trials_per_s_1_process=n / seq_wall,
        trials_per_s_2_workers=n / par_wall,
        trials_per_s_2_workers_after_start=steady,
        pool_start_and_2_trials_s=start_wall,
        batch_success_rate=float(np.mean([r.success for r in batch])),
    )
    rows.append((f"trials/s ({n} trials): 1 process / 2 workers", f"{n / seq_wall:.2f} / {n / par_wall:.2f}", "report"))
    rows.append(("2 workers: pool start + 2 trials / trials/s after start", f"{start_wall:.1f} s / {steady:.2f}", "report"))
    rows.append(("1-min load average during the run (2 cores)", f"{load:.1f}", "report"))

    # -- grasp labels on the canonical mug --------------------------------------------------------
    if not quick:
        from vil_app.sim.reference_grasps import mug_rim_grasp, offset_grasp, rotated_about_approach

        labels = {}
        for base_name, T in [("handle", mug_handle_grasp(obj)), ("rim", mug_rim_grasp(obj))]:
            cases = {
                base_name: (T, True),
                f"{base_name} +5cm x": (offset_grasp(T, [0.05, 0, 0]), False),
                f"{base_name} -5cm x": (offset_grasp(T, [-0.05, 0, 0]), False),
                f"{base_name} +5cm y": (offset_grasp(T, [0, 0.05, 0]), False),
                f"{base_name} -5cm y": (offset_grasp(T, [0, -0.05, 0]), False),
                f"{base_name} 5cm back": (offset_grasp(T, [0, 0, -0.05]), False),
                f"{base_name} rot 90": (rotated_about_approach(T, 90), False),
            }
            for name, (Tc, expect) in cases.items():
                r = world.run(Tc, seed=seed)
                labels[name] = {"expected": expect, "success": r.success, "reason": r.reason}
                rows.append((f"label: {name}", f"{'success' if r.success else 'fail'} ({r.reason})", "success" if expect else "fail"))
        results["labels"] = labels
        results["labels_correct"] = int(sum(v["expected"] == v["success"] for v in labels.values()))
        results["labels_total"] = len(labels)

    # -- reference grasps, jittered, floating and on a table ------------------------------------
    if not quick:
        from vil_app.sim.grasp_trial import GraspTrialConfig
        from vil_app.sim.reference_grasps import bottle_body_grasp, bottle_neck_grasp

        bottle_c = get_category("bottle").canonical()
        jitter = {}
        for name, o, T in [("mug handle", obj, mug_handle_grasp(obj)), ("mug rim", obj, mug_rim_grasp(obj)),
                           ("bottle neck", bottle_c, bottle_neck_grasp(bottle_c)),
                           ("bottle body", bottle_c, bottle_body_grasp(bottle_c))]:
            # the same 12 copies (+-8 mm, 8 deg) on the floating object and on the table
            copies = _jitter(T, np.random.default_rng([seed, len(jitter)]), 12, trans=0.008, rot_deg=8.0)
            for on_table in (False, True):
                w = GraspTrialWorld(o, GraspTrialConfig(on_table=on_table))
                res = [w.run(P, seed=i) for i, P in enumerate(copies)]
                key = f"{name}, {'on the table' if on_table else 'floating'}"
                jitter[key] = {"held": int(sum(r.success for r in res)), "trials": len(res),
                               "reasons": dict(Counter(r.reason for r in res))}
                rows.append((f"jittered {key}: held", f"{jitter[key]['held']} / {len(res)}", "report"))
        results["jittered_reference_grasps"] = jitter

    # -- rearrangement: the four tasks with hand-designed grasps and goals --------------------------
    if not quick:
        from vil_app.sim.rearrange import pour_goal, run_rearrange_trial
        from vil_app.sim.reference_grasps import bottle_body_grasp, bottle_neck_grasp

        bowl, container = get_category("bowl").canonical(), get_category("container").canonical()
        bottle = get_category("bottle").canonical()
        T_wt = make_T(t=[0.6, 0.0, 0.75])
        tasks = [
            ("mug rim -> container (place)", "place", obj, container, mug_rim_grasp(obj), make_T(t=[0, 0, 0.008])),
            ("mug handle -> bowl (pour)", "pour", obj, bowl, mug_handle_grasp(obj), pour_goal(obj, bowl, [0, -np.radians(120), 0])),
            ("bottle neck -> container (place)", "place", bottle, container, bottle_neck_grasp(bottle), make_T(t=[0, 0, 0.008])),
            ("bottle body -> bowl (pour)", "pour", bottle, bowl, bottle_body_grasp(bottle), pour_goal(bottle, bowl, [np.radians(120), 0, 0])),
        ]
        rearr = {}
        for name, kind, src, tgt, T_sh, goal in tasks:
            r = run_rearrange_trial(kind, src, tgt, T_sh, T_wt, goal, seed=seed)
            rearr[name] = {"success": r.success, "reason": r.reason, "wall_s": r.wall_time}
            rows.append((f"rearrange: {name}", f"{'success' if r.success else 'fail'} ({r.reason}), {r.wall_time:.1f} s", "success"))
        results["rearrange"] = rearr

    # -- IK -----------------------------------------------------------------------------------
    arm = ArmKinematics("right")
    grid = table_grasp_grid(quick)
    t0 = time.perf_counter()
    ok = [arm.ik(T, rng=np.random.default_rng([seed, i])).success for i, T in enumerate(grid)]
    ik_time = (time.perf_counter() - t0) / len(grid)
    results["ik_reachability"] = float(np.mean(ok))
    results["ik_grid_size"] = len(grid)
    results["ik_time_s"] = ik_time
    rows.append((f"IK reachability, table-top grid ({len(grid)} poses)", f"{100 * np.mean(ok):.1f} %", ">= 95 %"))
    pe, re = [], []
    for i in range(5 if quick else 50):
        q = arm.random_q(rng)
        T = arm.fk(q)
        res = arm.ik(T, rng=np.random.default_rng([seed, 1000 + i]))
        T2 = arm.fk(res.q)
        pe.append(float(np.linalg.norm(T2[:3, 3] - T[:3, 3])))
        re.append(float(rotation_angle_deg(T2[:3, :3], T[:3, :3])))
    results["roundtrip_max_pos_mm"] = 1000 * max(pe)
    results["roundtrip_max_rot_deg"] = max(re)
    rows.append((f"FK/IK round trip, max over {len(pe)}", f"{1000 * max(pe):.2f} mm / {max(re):.3f} deg", "1 mm / 0.5 deg"))
    rows.append(("IK time per pose (with restarts)", f"{1000 * ik_time:.0f} ms", "report"))

    print_table("bench sim (2-core CPU)", ("measure", "value", "target"), rows)
    return results


SUITE = BenchSuite("sim", "grasp trial speed, mug grasp labels, IK reachability and round trip", run)
