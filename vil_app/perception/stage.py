"""``perceive(demo, cfg, rec) -> Demonstration``: the perception stage, frame by frame.

1. depth check (most frames without depth -> error naming them);
2. the table plane from the first frames, the skin colour from frames spread over the video;
3. per frame: hand segmentation + model fit (warm-started), object tracking (the hand excluded,
   the hand motion as an ICP guess);
4. roles, t_g / t_T, grasp pose, clouds, the source's registered motion and relation at t_T;
5. the movement primitive of the palm, with the grasp as its via-point phase;
6. optional Rerun logging (a second, lazy pass over the frames).
"""

from __future__ import annotations

import dataclasses
import time
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from vil_app.config import to_dict
from vil_app.demo.format import Demo
from vil_app.errors import VilError
from vil_app.geometry.se3 import apply_T, invert_T
from vil_app.motion.vmp import VMP
from vil_app.objects import human_hand as hh
from vil_app.perception.config import PerceptionConfig
from vil_app.perception.demonstration import Demonstration
from vil_app.perception.grasp import (
    _ranges,
    body_of_revolution,
    centroid_track,
    grasp_poses,
    grasp_timing,
    hand_source_distance,
    register_revolution,
    registration_start,
    resting_cloud,
    source_view,
)
from vil_app.perception.hand import HAND_ESTIMATORS, FrameObservation, HandFrame, calibrate_skin
from vil_app.perception.objects import OBJECT_SEGMENTERS, ObjectTrack, assign_roles
from vil_app.perception.scene import estimate_table, pointmap_world


def _fill_poses(T: np.ndarray, ok: np.ndarray) -> np.ndarray:
    """Interpolate poses over frames where ``ok`` is False (slerp + lerp; ends held)."""
    idx = np.nonzero(ok)[0]
    out = T.copy()
    if len(idx) == 0:
        return out
    n = len(T)
    t = np.arange(n)
    for d in range(3):
        out[:, d, 3] = np.interp(t, idx, T[idx, d, 3])
    if len(idx) == 1:
        out[:, :3, :3] = T[idx[0], :3, :3]
    else:
        sl = Slerp(idx, Rotation.from_matrix(T[idx, :3, :3]))
        out[:, :3, :3] = sl(np.clip(t, idx[0], idx[-1])).as_matrix()
    out[:, 3] = [0, 0, 0, 1]
    return out


def _fill_array(a: np.ndarray, ok: np.ndarray) -> np.ndarray:
    idx = np.nonzero(ok)[0]
    out = a.copy()
    if len(idx) == 0:
        return out
    flat = a.reshape(len(a), -1)
    res = out.reshape(len(a), -1)
    t = np.arange(len(a))
    for j in range(flat.shape[1]):
        res[:, j] = np.interp(t, idx, flat[idx, j])
    return res.reshape(a.shape)


def check_depth(demo: Demo, cfg: PerceptionConfig) -> None:
    """Raise when most frames have (almost) no depth, naming the frames."""
    bad = []
    for i in range(demo.n_frames):
        d = demo.depth(i)
        if float((d > 0).mean()) < cfg.min_depth_fraction:
            bad.append(i)
    if len(bad) > cfg.max_missing_depth_share * demo.n_frames:
        raise VilError(f"depth is missing in {len(bad)} of {demo.n_frames} frames (frames {_ranges(np.array(bad))}: "
                       f"valid depth covers less than {cfg.min_depth_fraction:.0%} of the image); check depth/ and "
                       "camera.yaml's depth_scale", stage="perception")


def perceive(demo: Demo, cfg: PerceptionConfig | None = None, rec: Any = None) -> Demonstration:
    """Turn an RGB-D demonstration video into a :class:`Demonstration` (see module docstring).

    ``rec`` (a ``rerun.RecordingStream``) receives the perception recording when given."""
    cfg = cfg or PerceptionConfig()
    timings: dict[str, float] = {}
    t0 = time.perf_counter()
    n = demo.n_frames
    K = demo.intrinsics
    T_wc = demo.T_world_cam
    if n < 4:
        raise VilError(f"demo {demo.path} has {n} frames; perception needs at least 4", stage="perception")
    check_depth(demo, cfg)
    pooled = np.concatenate([pointmap_world(demo.depth(i), K, T_wc)[::2, ::2].reshape(-1, 3) for i in range(min(cfg.table_frames, n))])
    table = estimate_table(pooled, cfg.table, where=f" in frames 0-{min(cfg.table_frames, n) - 1}")
    samples = []
    for i in np.unique(np.linspace(0, n - 1, cfg.skin_calibration_frames).astype(int)):
        samples.append((demo.rgb(int(i)), pointmap_world(demo.depth(int(i)), K, T_wc)))
    skin = calibrate_skin(samples, table, cfg.hand)
    if skin is None:
        raise VilError(f"no hand found: no skin-coloured pixels above the table in frames "
                       f"{', '.join(str(int(i)) for i in np.unique(np.linspace(0, n - 1, cfg.skin_calibration_frames).astype(int)))} "
                       "(set hand.skin_rgb for this video)", stage="perception")
    hand_cfg = dataclasses.replace(cfg.hand, skin_rgb=skin)
    side = demo.task.hand or "right"
    timings["setup_s"] = time.perf_counter() - t0

    hand_est = HAND_ESTIMATORS.get(cfg.hand.backend)(hand_cfg, side, demo)
    segmenter = OBJECT_SEGMENTERS.get(cfg.objects.backend)(cfg.objects, demo)
    hands: list[HandFrame] = []
    t_hand = t_obj = 0.0
    for fr in demo:
        pw = pointmap_world(fr.depth, K, T_wc)
        obs = FrameObservation(fr.index, fr.rgb, fr.depth, pw, K, T_wc, table)
        a = time.perf_counter()
        hf = hand_est.step(obs)
        b = time.perf_counter()
        segmenter.step(obs, hf)
        t_obj += time.perf_counter() - b
        t_hand += b - a
        hands.append(hf)
    timings["hand_s"] = t_hand
    timings["objects_s"] = t_obj
    tracks = segmenter.finish()

    ok = np.array([h.state is not None for h in hands])
    if ok.sum() < cfg.min_hand_frames:
        seen = np.nonzero(ok)[0]
        raise VilError(f"no hand found: the hand was fitted in {int(ok.sum())} of {n} frames "
                       f"({'frames ' + _ranges(seen) if len(seen) else 'none'}); need at least {cfg.min_hand_frames}",
                       stage="perception")
    t2 = time.perf_counter()
    eye = np.eye(4)
    wrist = np.stack([h.state.T_world_wrist if h.state is not None else eye for h in hands])
    joints = np.stack([h.state.joints if h.state is not None else np.zeros(hh.N_JOINTS) for h in hands])
    kps = np.stack([h.state.keypoints if h.state is not None else np.zeros((21, 3)) for h in hands])
    wrist = _fill_poses(wrist, ok)
    joints = _fill_array(joints, ok)
    kps = _fill_array(kps, ok)
    palm = hh.palm_frame(wrist)
    conf = np.array([h.confidence for h in hands])

    hand_pts = [h.state.keypoints if h.state is not None else None for h in hands]
    dists = {id(t): hand_source_distance(hand_pts, t.T_world_obj, t.model_points) for t in tracks}
    src, tgt = assign_roles(tracks, lambda t: float(np.min(dists[id(t)])))
    d_src = dists[id(src)]
    t_g, t_T = grasp_timing(demo.fps, src.T_world_obj, src.model_points, palm, ok, d_src, cfg.grasp)

    def cloud(track: ObjectTrack, t: int) -> np.ndarray:
        return apply_T(track.T_world_obj[t], track.model_points)

    src_tg, src_tT = cloud(src, t_g), cloud(src, t_T)
    tgt_tg, tgt_tT = cloud(tgt, t_g), cloud(tgt, t_T)
    motion_track = registration_start(demo.task.kind, palm[t_g], palm[t_T], src_tg, src_tT)
    # a body of revolution is registered by its profile, on a view segmented afresh: for a placed
    # source in the last frame (it rests from t_T on; the hand has gone farthest), else at t_T
    rest = resting_cloud(src.T_world_obj, src.seen_points, t_g, cfg.grasp.voxel_m)
    axis = body_of_revolution(rest, table, cfg.grasp)
    motion_rev = None
    if axis is not None:
        placed = demo.task.kind == "place"
        t_v = n - 1 if placed else t_T
        view = source_view(pointmap_world(demo.depth(t_v), K, T_wc), hands[t_v].mask, table, apply_T(motion_track, rest),
                           cloud(tgt, t_v), placed, cfg.grasp)
        motion_rev = register_revolution(rest, axis, view, motion_track, table, cfg.grasp)
    T_ws, T_wt, T_sp, motion, T_ts = grasp_poses(t_g, t_T, palm, src_tg, src_tT, src.seen_points[t_T], tgt_tT,
                                                 motion_track, cfg.grasp, motion=motion_rev)
    # the source frame through the video (its tracked motion applied to the frame at t_g)
    T_world_source = np.einsum("nij,jk->nik", src.T_world_obj, invert_T(src.T_world_obj[t_g]) @ T_ws)
    T_world_target = np.einsum("nij,jk->nik", tgt.T_world_obj, invert_T(tgt.T_world_obj[t_T]) @ T_wt)
    vmp = VMP.fit([palm], durations=[(n - 1) / demo.fps], valid=[ok], cfg=cfg.vmp)
    timings["grasp_s"] = time.perf_counter() - t2
    timings["total_s"] = time.perf_counter() - t0

    full_cfg = dataclasses.replace(cfg, hand=hand_cfg)
    dem = Demonstration(
        task=demo.task.task, kind=demo.task.kind, source_category=demo.task.source_category,
        target_category=demo.task.target_category, fps=float(demo.fps), n_frames=n, hand_side=side,
        image_size=(K.width, K.height), T_world_cam=T_wc, T_world_table=table.T_world_table,
        T_world_palm=palm, T_world_wrist=wrist, joints=joints, keypoints=kps, hand_confidence=conf, hand_observed=ok,
        T_world_source=T_world_source, T_world_target=T_world_target,
        source_visible=src.n_visible, target_visible=tgt.n_visible, source_masks=src.masks, target_masks=tgt.masks,
        t_g=t_g, t_T=t_T, T_world_source_tg=T_ws, T_world_target_tT=T_wt, T_source_palm=T_sp,
        source_motion=motion, T_target_source_tT=T_ts,
        source_cloud_tg=src_tg, source_cloud_tT=src_tT, target_cloud_tg=tgt_tg, target_cloud_tT=tgt_tT,
        vmp=vmp, grasp_phase=1.0 - t_g / (n - 1), config=to_dict(full_cfg), timings=timings, demo_path=str(demo.path),
    )
    if rec is not None:
        from vil_app.perception.viz import log_demonstration

        log_demonstration(rec, demo, dem, tracks=(src, tgt))
    return dem


def source_centroids(dem: Demonstration) -> np.ndarray:
    """(N, 3) the source frame's origin per frame."""
    return dem.T_world_source[:, :3, 3]


__all__ = ["perceive", "check_depth", "centroid_track", "source_centroids"]
