"""Rerun logging of ``vil-app learn`` (``learn.rrd``). Receives the recording; never computes.

Entities: ``demo/...`` (perception's own logging: video, masks, hand, clouds), ``mimo/demo_<i>/``
(reconstructed meshes, P_r clouds, demo grasp human palm + retargeted robot hand, keypoint),
``grasping/canonical`` (canonical source mesh), ``grasping/candidates`` (coloured by descriptor
similarity to the demo grasp), ``grasping/fused`` (by origin), ``grasping/gmm/samples``,
``sim/grasp_trials/outcomes`` (green success / red failure), ``sim/grasp_trials/trial_<i>/...``
(animated on ``sim_time``), ``sim/rearrange/...`` (goal relation and outcomes),
``metrics/counts/<stage>`` and ``summary`` (per-stage counts). The ``stage`` timeline numbers the
stages.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import rerun as rr

from vil_app.geometry.se3 import apply_T
from vil_app.viz.core import TIMELINE_SIM, log_mesh, log_points, set_stage
from vil_app.viz.rgbd import log_axes, log_frames

SUCCESS = (40, 200, 60)
FAILURE = (220, 50, 40)
UNTESTED = (150, 150, 150)
ORIGIN_COLOURS = {"discriminated": (240, 170, 30), "transferred": (170, 60, 230), "registered": (40, 200, 120), "perturbed": (80, 160, 240)}
_STAGE_IDS = {"demo": 0, "mimo": 1, "references": 2, "candidates": 3, "fusion": 4, "grasp_trials": 5,
              "rearrange_trials": 6, "instance_trials": 7, "gmm": 8, "summary": 9}


def _stage(rec: rr.RecordingStream, name: str) -> None:
    set_stage(rec, _STAGE_IDS[name])


def _grasp_centres(poses: np.ndarray, hand: Any) -> np.ndarray:
    c = np.asarray(hand.grasp_centre_nominal, dtype=np.float64)
    return np.einsum("nij,j->ni", poses[:, :3, :3], c) + poses[:, :3, 3]


def similarity_colours(values: np.ndarray) -> np.ndarray:
    """Blue (least similar) -> yellow (most similar) per value, uint8 (N, 3)."""
    v = np.asarray(values, dtype=np.float64)
    s = (v - v.min()) / max(float(np.ptp(v)), 1e-12) if v.size else v
    lo, hi = np.array([40, 60, 200]), np.array([250, 220, 30])
    return (lo[None] + s[:, None] * (hi - lo)[None]).astype(np.uint8)


def log_demo(rec: rr.RecordingStream, demo: Any, dem: Any, index: int, video: bool = True) -> None:
    """Demo 0: perception's recording (video, masks, hand, events) plus the objects' clouds per
    frame; every demo: its grasp (palm frame) and clouds under ``demo/demo_<i>``."""
    from vil_app.perception.viz import SOURCE_COLOR, TARGET_COLOR, log_demonstration

    _stage(rec, "demo")
    if index == 0 and video:
        log_demonstration(rec, demo, dem, tracks=None)
        inv_s = np.linalg.inv(dem.T_world_source_tg)
        inv_t = np.linalg.inv(dem.T_world_target_tT)
        for i in range(dem.n_frames):
            rec.set_time("frame", sequence=i)
            log_points(rec, "demo/objects/source/cloud", apply_T(dem.T_world_source[i] @ inv_s, dem.source_cloud_tg), SOURCE_COLOR)
            log_points(rec, "demo/objects/target/cloud", apply_T(dem.T_world_target[i] @ inv_t, dem.target_cloud_tT), TARGET_COLOR)
        rec.reset_time()
        _stage(rec, "demo")
    log_axes(rec, f"demo/demo_{index}/palm_tg", dem.T_world_palm[dem.t_g], length=0.05, static=True)
    log_points(rec, f"demo/demo_{index}/source_tg", dem.source_cloud_tg, SOURCE_COLOR, static=True)
    log_points(rec, f"demo/demo_{index}/target_tT", dem.target_cloud_tT, TARGET_COLOR, static=True)


def log_reconstruction(rec: rr.RecordingStream, r: Any, index: int) -> None:
    _stage(rec, "mimo")
    base = f"mimo/demo_{index}"
    log_mesh(rec, f"{base}/source_mesh", r.source_mesh, (230, 120, 70))
    log_mesh(rec, f"{base}/target_mesh", r.target_mesh, (70, 140, 230))
    log_points(rec, f"{base}/source_points_tg", r.source_points_tg, (230, 90, 40), static=True)
    log_points(rec, f"{base}/source_points_tT", r.source_points_tT, (240, 160, 120), static=True)
    log_points(rec, f"{base}/target_points_tT", r.target_points_tT, (40, 140, 230), static=True)


def log_references(rec: rr.RecordingStream, ref: Any, r: Any, index: int, canon_src: Any, canon_tgt: Any) -> None:
    _stage(rec, "references")
    base = f"mimo/demo_{index}"
    log_axes(rec, f"{base}/grasp/human_palm", ref.T_world_humanpalm, length=0.04, static=True)
    log_axes(rec, f"{base}/grasp/robot_hand", ref.T_world_robothand, length=0.07, static=True)
    log_points(rec, f"{base}/keypoint", ref.T_world_keypoint[:3, 3][None], (250, 250, 0), radii=0.008, static=True)
    if np.isfinite(ref.T_world_canon_source).all():  # the canonical source registered on the demo's at t_g
        T = ref.T_world_canon_source
        rec.log(f"{base}/registered_source", rr.Transform3D(translation=T[:3, 3], mat3x3=T[:3, :3]), static=True)
        log_mesh(rec, f"{base}/registered_source/mesh", canon_src.mesh, (120, 220, 160))
    # the demonstrated relation transferred to the canonical objects
    log_mesh(rec, "mimo/canonical_relation/target", canon_tgt.mesh, (70, 140, 230))
    rec.log("mimo/canonical_relation/source", rr.Transform3D(translation=ref.T_target_source_goal[:3, 3],
                                                             mat3x3=ref.T_target_source_goal[:3, :3]), static=True)
    log_mesh(rec, "mimo/canonical_relation/source/mesh", canon_src.mesh, (230, 120, 70))
    log_points(rec, "mimo/canonical_relation/keypoint", ref.T_target_keypoint[:3, 3][None], (250, 250, 0), radii=0.008,
               static=True)


def log_candidates(rec: rr.RecordingStream, canon_src: Any, cands: Any, hand: Any) -> None:
    _stage(rec, "candidates")
    log_mesh(rec, "grasping/canonical", canon_src.mesh, (200, 200, 200))
    log_points(rec, "grasping/candidates/all", _grasp_centres(cands.poses, hand), UNTESTED, radii=0.002, static=True)


def log_fusion(rec: rr.RecordingStream, cands: Any, fus: Any, hand: Any) -> None:
    _stage(rec, "fusion")
    sim = -fus.candidate_distance[0]
    log_points(rec, "grasping/candidates/similarity", _grasp_centres(cands.poses, hand), similarity_colours(sim),
               radii=0.003, static=True)
    cols = np.array([ORIGIN_COLOURS.get(o, UNTESTED) for o in fus.origin], dtype=np.uint8)
    log_points(rec, "grasping/fused/centres", _grasp_centres(fus.poses, hand), cols, radii=0.004, static=True)
    log_frames(rec, "grasping/fused/frames", fus.poses, length=0.02, radius=0.0008, static=True)


def log_grasp_trials(rec: rr.RecordingStream, canon_src: Any, fus: Any, gt: Any, hand: Any) -> None:
    _stage(rec, "grasp_trials")
    t = np.nonzero(gt.tested)[0]  # later rounds may leave the least demo-like grasps untested
    cols = np.where(gt.success[t, None], np.array(SUCCESS)[None], np.array(FAILURE)[None]).astype(np.uint8)
    rec.log("sim/grasp_trials/outcomes", rr.Points3D(_grasp_centres(fus.poses[t], hand).astype(np.float32), colors=cols,
                                                     radii=0.004, labels=[str(x) for x in gt.reason[t]]), static=True)
    log_mesh(rec, "sim/grasp_trials/canonical", canon_src.mesh, (200, 200, 200))
    for i, tr in gt.traces.items():
        base = f"sim/grasp_trials/trial_{i}"
        log_mesh(rec, f"{base}/object/mesh", canon_src.mesh, SUCCESS if gt.success[i] else FAILURE)
        for t, Tp, To in zip(tr.times, tr.T_world_palm, tr.T_world_obj):
            rec.set_time(TIMELINE_SIM, duration=float(t))
            rec.log(f"{base}/object", rr.Transform3D(translation=To[:3, 3], mat3x3=To[:3, :3]))
            rec.log(f"{base}/hand", rr.Transform3D(translation=Tp[:3, 3], mat3x3=Tp[:3, :3]))
            rec.log(f"{base}/hand", rr.TransformAxes3D(axis_length=0.05))
        rec.reset_time()
        rec.log(f"{base}/outcome", rr.TextDocument(f"trial {i}: {gt.reason[i]}"), static=True)
    _stage(rec, "grasp_trials")


def log_rearrange(rec: rr.RecordingStream, canon_src: Any, canon_tgt: Any, fus: Any, rt: Any, G: np.ndarray,
                  cfg: Any) -> None:
    _stage(rec, "rearrange_trials")
    log_mesh(rec, "sim/rearrange/target", canon_tgt.mesh, (70, 140, 230))
    rec.log("sim/rearrange/goal_source", rr.Transform3D(translation=G[:3, 3], mat3x3=G[:3, :3]), static=True)
    log_mesh(rec, "sim/rearrange/goal_source/mesh", canon_src.mesh, (230, 120, 70))
    idx = np.nonzero(rt.tested)[0]
    if len(idx):
        frames = G[None] @ fus.poses[idx]
        cols = np.where(rt.success[idx, None], np.array(SUCCESS)[None], np.array(FAILURE)[None]).astype(np.uint8)
        rec.log("sim/rearrange/outcomes", rr.Points3D(frames[:, :3, 3].astype(np.float32), colors=cols, radii=0.005,
                                                      labels=[str(rt.reason[i]) for i in idx]), static=True)


def log_instance_trials(rec: rr.RecordingStream, canon_src: Any, poses: np.ndarray, inst: Any, keep: np.ndarray,
                        hand: Any) -> None:
    """The grasps bound for the GMM on the canonical source, coloured by the fraction of the
    training instances they held (red 0 -> green 1), labelled with it; the kept ones larger."""
    _stage(rec, "instance_trials")
    rate = inst.rate
    cols = (np.array(FAILURE)[None] + rate[:, None] * (np.array(SUCCESS) - np.array(FAILURE))[None]).astype(np.uint8)
    rec.log("sim/instance_trials/rates", rr.Points3D(_grasp_centres(poses, hand).astype(np.float32), colors=cols,
                                                     radii=np.where(keep, 0.005, 0.003).astype(np.float32),
                                                     labels=[f"{r:.2f}" + (" kept" if k else "") for r, k in zip(rate, keep)]),
            static=True)
    log_mesh(rec, "sim/instance_trials/canonical", canon_src.mesh, (200, 200, 200))
    rec.log("sim/instance_trials/instances", rr.TextDocument(
        "\n".join(f"{name}: {int(inst.success[:, j].sum())} of {len(rate)} held" for j, name in enumerate(inst.instances))),
        static=True)


def log_gmm(rec: rr.RecordingStream, canon_src: Any, gmm: Any, n: int, seed: int, hand: Any) -> None:
    _stage(rec, "gmm")
    samples = gmm.sample(n, np.random.default_rng(seed + 12345))
    log_points(rec, "grasping/gmm/samples", _grasp_centres(samples, hand), (250, 80, 200), radii=0.003, static=True)
    log_frames(rec, "grasping/gmm/sample_frames", samples, length=0.02, radius=0.0008, static=True)
    log_frames(rec, "grasping/gmm/means", gmm.mean_poses(), length=0.04, radius=0.002, static=True)


def log_summary(rec: rr.RecordingStream, records: list[Any]) -> None:
    _stage(rec, "summary")
    lines = ["| stage | cached | seconds | counts |", "|---|---|---|---|"]
    for r in records:
        counts = ", ".join(f"{k.strip()}: {v}" for k, v in r.summary.items())
        lines.append(f"| {r.name} | {'yes' if r.cached else 'no'} | {r.seconds:.1f} | {counts} |")
        for k, v in r.summary.items():
            if isinstance(v, (int, float)) and not isinstance(v, bool):
                rec.log(f"metrics/counts/{r.name}/{k.strip().replace(' ', '_')}", rr.Scalars(float(v)))
    rec.log("summary", rr.TextDocument("\n".join(lines), media_type=rr.MediaType.MARKDOWN), static=True)
