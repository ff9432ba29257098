"""Rerun logging of the perception stage (entity tree of DESIGN.md under ``demo/``).

Per frame (timeline ``frame``): ``demo/camera/{rgb,depth}``, ``demo/camera/masks`` (source 1,
target 2), ``demo/hand`` (21-keypoint skeleton), ``demo/hand/palm`` (palm frame),
``demo/objects/{source,target}/cloud``; static: ``demo/table``, ``demo/grasp`` (palm frame at
t_g and the source cloud then), ``demo/release`` (the source as tracked and as the registered
relation puts it at t_T, the target), ``demo/primitive`` (the movement primitive's trajectory),
and ``demo/events`` text markers at t_g and t_T.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import rerun as rr

from vil_app.geometry.se3 import apply_T
from vil_app.viz.core import TIMELINE_FRAME
from vil_app.viz.hand import log_hand_skeleton
from vil_app.viz.rgbd import log_axes, log_rgbd, log_segmentation_labels

SOURCE_COLOR = (230, 90, 40)
TARGET_COLOR = (40, 140, 230)


class _Frame:
    def __init__(self, rgb: np.ndarray, depth: np.ndarray) -> None:
        self.rgb = rgb
        self.depth = depth


def log_demonstration(rec: rr.RecordingStream, demo: Any, dem: Any, tracks: tuple[Any, Any] | None = None) -> None:
    """Log the perceived demonstration over the video's frames."""
    K = demo.intrinsics
    log_segmentation_labels(rec, "demo/camera/masks", {1: "source", 2: "target"}, {1: SOURCE_COLOR, 2: TARGET_COLOR})
    # table patch and the primitive, static
    T_t = dem.T_world_table
    g = np.stack(np.meshgrid(np.linspace(-0.4, 0.4, 9), np.linspace(-0.4, 0.4, 9)), -1).reshape(-1, 2)
    rec.log("demo/table", rr.Points3D(apply_T(T_t, np.c_[g, np.zeros(len(g))]).astype(np.float32), radii=0.002,
                                      colors=(170, 130, 90)), static=True)
    traj = dem.vmp.rollout(200)[:, :3, 3]
    rec.log("demo/primitive", rr.LineStrips3D([traj.astype(np.float32)], colors=(240, 200, 40), radii=0.002), static=True)
    rec.log("demo/primitive/observed", rr.LineStrips3D([dem.T_world_palm[dem.hand_observed, :3, 3].astype(np.float32)],
                                                       colors=(120, 120, 120), radii=0.001), static=True)
    log_axes(rec, "demo/grasp/palm", dem.T_world_palm[dem.t_g], length=0.06, static=True)
    rec.log("demo/grasp/source_cloud", rr.Points3D(dem.source_cloud_tg.astype(np.float32), colors=SOURCE_COLOR, radii=0.002),
            static=True)
    rec.log("demo/release/source_cloud", rr.Points3D(dem.source_cloud_tT.astype(np.float32), colors=SOURCE_COLOR, radii=0.002),
            static=True)
    # where the registered relation puts the source at t_T (its cloud at t_g moved by the registered
    # motion), beside where the tracker has it (``source_cloud``)
    rec.log("demo/release/source_registered",
            rr.Points3D(apply_T(dem.source_motion, dem.source_cloud_tg).astype(np.float32), colors=(250, 200, 60), radii=0.002),
            static=True)
    rec.log("demo/release/target_cloud", rr.Points3D(dem.target_cloud_tT.astype(np.float32), colors=TARGET_COLOR, radii=0.002),
            static=True)
    for i in range(dem.n_frames):
        rec.set_time(TIMELINE_FRAME, sequence=i)
        log_rgbd(rec, "demo/camera", _Frame(demo.rgb(i), demo.depth(i)), K, dem.T_world_cam, jpeg_quality=85,
                 depth_scale=float(demo.camera.depth_scale), log_pinhole=(i == 0))
        lab = np.zeros(dem.source_masks.shape[1:], np.uint8)
        lab[dem.source_masks[i]] = 1
        lab[dem.target_masks[i]] = 2
        rec.log("demo/camera/masks", rr.SegmentationImage(lab))
        if dem.hand_observed[i]:
            log_hand_skeleton(rec, "demo/hand", dem.keypoints[i])
            log_axes(rec, "demo/hand/palm_frame", dem.T_world_palm[i], length=0.04)
        else:
            rec.log("demo/hand", rr.Clear(recursive=False))
        if tracks is not None:
            for role, tr, col in (("source", tracks[0], SOURCE_COLOR), ("target", tracks[1], TARGET_COLOR)):
                pts = tr.seen_points[i]
                rec.log(f"demo/objects/{role}/cloud", rr.Points3D(pts.astype(np.float32), colors=col, radii=0.002))
        if i == dem.t_g:
            rec.log("demo/events", rr.TextLog(f"grasp (t_g = {i})"))
        if i == dem.t_T:
            rec.log("demo/events", rr.TextLog(f"release / task pose (t_T = {i})"))
