"""Rerun helpers write the entities a reader finds again; layouts and input checks."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import rerun.chunk as rc
import trimesh

from vil_app.errors import VilError
from vil_app.geometry.se3 import make_T
from vil_app.rendering.camera import Intrinsics, look_at
from vil_app.rendering.raycast import SceneObject, render_rgbd
from vil_app.viz.blueprint import BLUEPRINTS, get_blueprint, send_blueprint
from vil_app.viz.core import (
    close_recording,
    log_mesh,
    log_scalar,
    open_recording,
    read_entity_paths,
    set_frame,
    set_sim_time,
)
from vil_app.viz.hand import HAND_BONES, KEYPOINT_NAMES, log_hand_skeleton
from vil_app.viz.rgbd import log_axes, log_frames, log_rgbd, log_segmentation_labels

K = Intrinsics.azure_kinect_nfov_binned().scaled(0.25)


def test_recording_holds_camera_hand_and_axes(tmp_path: Path) -> None:
    ball = trimesh.creation.icosphere(subdivisions=2, radius=0.1)
    T_cam = look_at(np.array([0.0, -0.6, 0.6]), np.zeros(3))
    objs = [SceneObject("ball", ball, np.eye(4), color=(220, 40, 40), instance_id=2)]
    path = tmp_path / "rec.rrd"
    rec = open_recording("vil-app-test", path)
    send_blueprint(rec, "demo")
    log_mesh(rec, "demo/objects/source", ball)
    log_segmentation_labels(rec, "demo/camera/seg", {2: "ball"})
    for i in range(3):
        set_frame(rec, i)
        set_sim_time(rec, i / 15.0)
        frame = render_rgbd(objs, K, T_cam)
        log_rgbd(rec, "demo/camera", frame, K, T_cam, jpeg_quality=80 if i == 0 else None)
        log_hand_skeleton(
            rec, "demo/hand/keypoints", np.random.default_rng(i).normal(size=(21, 3)) * 0.05
        )
        log_axes(rec, "demo/hand/palm", make_T(t=(0.0, 0.0, 0.1 * i)))
        log_frames(
            rec, "grasping/candidates", np.stack([make_T(t=(0.01 * k, 0, 0)) for k in range(4)])
        )
        log_scalar(rec, "metrics/loss", 1.0 / (i + 1))
    close_recording(rec)

    paths = read_entity_paths(path)
    for e in (
        "demo/camera",
        "demo/camera/rgb",
        "demo/camera/depth",
        "demo/camera/seg",
        "demo/hand/keypoints",
        "demo/hand/palm",
        "demo/objects/source",
        "grasping/candidates",
        "metrics/loss",
    ):
        assert f"/{e}" in paths, (e, sorted(paths))

    # The depth image is stored as uint16 millimetres and the pinhole carries the intrinsics.
    columns: dict[str, set[str]] = {}
    for chunk in rc.RrdReader(str(path)).stream():
        columns.setdefault(str(chunk.entity_path), set()).update(
            str(c) for c in chunk.to_record_batch().schema.names
        )
    assert any("DepthImage" in c for c in columns["/demo/camera/depth"])
    assert any("Pinhole" in c for c in columns["/demo/camera"])
    assert any("AnnotationContext" in c for c in columns["/demo/hand/keypoints"])
    assert any("Points3D:keypoint_ids" in c for c in columns["/demo/hand/keypoints"])


def test_hand_skeleton_definition() -> None:
    assert len(KEYPOINT_NAMES) == 21 and KEYPOINT_NAMES[0] == "wrist"
    assert (
        KEYPOINT_NAMES[4] == "thumb_tip"
        and KEYPOINT_NAMES[8] == "index_tip"
        and KEYPOINT_NAMES[20] == "little_tip"
    )
    assert len(set(HAND_BONES)) == len(HAND_BONES)
    # Every keypoint is connected; the skeleton is one connected tree plus the knuckle line.
    assert {i for b in HAND_BONES for i in b} == set(range(21))


def test_input_errors(tmp_path: Path) -> None:
    rec = open_recording("vil-app-test", tmp_path / "bad.rrd")
    try:
        with pytest.raises(VilError, match="21, 3"):
            log_hand_skeleton(rec, "demo/hand", np.zeros((20, 3)))
        frame = render_rgbd(
            [SceneObject("b", trimesh.creation.box(), make_T(t=(0, 0, 2)))], K, np.eye(4)
        )
        with pytest.raises(VilError, match="do not agree"):
            log_rgbd(rec, "demo/camera", frame, K.scaled(2.0), np.eye(4))
        with pytest.raises(VilError, match="unknown viewer layout"):
            get_blueprint("nope")
    finally:
        close_recording(rec)
    assert {"demo", "learn", "execute"} <= set(BLUEPRINTS)
    for name in BLUEPRINTS:
        get_blueprint(name)
