"""Hand and object backends on a few frames of a small generated demo."""

from __future__ import annotations

import dataclasses
import shutil
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from vil_app.demo.format import load_demo
from vil_app.demo.ground_truth import GT_DIR, load_ground_truth
from vil_app.errors import VilError
from vil_app.geometry.se3 import invert_T, rotation_angle_deg
from vil_app.objects import human_hand as hh
from vil_app.perception.config import PerceptionConfig
from vil_app.perception.hand import HAND_ESTIMATORS, FrameObservation, HandFrame, calibrate_skin, skin_mask
from vil_app.perception.objects import OBJECT_SEGMENTERS
from vil_app.perception.scene import estimate_table, pointmap_world


def _obs(demo, i: int, table=None) -> FrameObservation:
    fr = demo.frame(i)
    pw = pointmap_world(fr.depth, demo.intrinsics, demo.T_world_cam)
    if table is None:
        table = estimate_table(pw.reshape(-1, 3))
    return FrameObservation(i, fr.rgb, fr.depth, pw, demo.intrinsics, demo.T_world_cam, table)


def test_registries() -> None:
    assert {"fit", "keypoints-file"} <= set(HAND_ESTIMATORS.names())
    assert {"geometric", "masks-dir"} <= set(OBJECT_SEGMENTERS.names())
    with pytest.raises(VilError, match="known"):
        HAND_ESTIMATORS.get("mesh-graphormer")


def test_skin_segmentation_and_model_fit(small_demo: Path) -> None:
    demo = load_demo(small_demo)
    gt = load_ground_truth(small_demo)
    seg = np.load(small_demo / GT_DIR / "seg.npz")["seg"]
    cfg = PerceptionConfig().hand
    i = gt.t_grasp // 2  # reaching: the hand free
    obs = _obs(demo, i)
    samples = [(o.rgb, o.points_world) for o in (_obs(demo, k, obs.table) for k in np.linspace(0, demo.n_frames - 1, 6).astype(int))]
    skin = calibrate_skin(samples, obs.table, cfg)
    assert skin is not None
    cfg = dataclasses.replace(cfg, skin_rgb=skin)
    m = skin_mask(obs.rgb, obs.points_world, obs.table, cfg)
    g = seg[i] == 4
    assert (m & g).sum() / (m | g).sum() > 0.7
    # the fit where the hand is wholly in view: the frame of the reach's first half where most of
    # it is seen (from t_grasp // 2 on, half of this demo's hand has left the view; the fit there
    # was 32 deg off on a 2-core AMD EPYC machine, where earlier machines passed)
    j = int(np.argmax((seg[: i + 1] == 4).sum(axis=(1, 2))))
    # tracked from the first frame (fresh multi-start, then warm-started frame to frame)
    est = HAND_ESTIMATORS.get("fit")(cfg, "right", demo)
    fits = [est.step(_obs(demo, k, obs.table)) for k in range(i + 1)]
    hf = fits[j]
    assert hf.state is not None and hf.confidence > 0.5
    assert np.linalg.norm(hf.state.T_world_wrist[:3, 3] - gt.T_world_wrist[j, :3, 3]) < 0.02
    assert rotation_angle_deg(hh.palm_frame(hf.state.T_world_wrist)[:3, :3], gt.T_world_palm[j, :3, :3]) < 25
    hf = fits[i]
    # the hand/arm pixels of the fitted model cover the observed hand
    assert (hf.mask & g).sum() / g.sum() > 0.8


def test_keypoints_file_backend(small_demo: Path, tmp_path: Path) -> None:
    d = tmp_path / "demo"
    shutil.copytree(small_demo, d)
    gt = load_ground_truth(d)
    T_cam_world = invert_T(load_demo(d).T_world_cam)
    kp_cam = gt.keypoints_world @ T_cam_world[:3, :3].T + T_cam_world[:3, 3]
    valid = np.ones(len(kp_cam), bool)
    valid[2] = False
    np.savez(d / "hand_keypoints.npz", keypoints=kp_cam, valid=valid)
    demo = load_demo(d)
    est = HAND_ESTIMATORS.get("keypoints-file")(PerceptionConfig().hand, "right", demo)
    table = _obs(demo, 0).table
    for i in range(4):
        hf = est.step(_obs(demo, i, table))
        if i == 2:
            assert hf.state is None and hf.confidence == 0.0
            continue
        assert hf.state is not None
        assert np.linalg.norm(hf.state.T_world_wrist[:3, 3] - gt.T_world_wrist[i, :3, 3]) < 0.005
        assert rotation_angle_deg(hh.palm_frame(hf.state.T_world_wrist)[:3, :3], gt.T_world_palm[i, :3, :3]) < 5
        assert np.linalg.norm(hf.state.keypoints - gt.keypoints_world[i], axis=1).mean() < 0.006
    with pytest.raises(VilError, match="hand_keypoints.npz"):
        HAND_ESTIMATORS.get("keypoints-file")(PerceptionConfig().hand, "right", load_demo(small_demo))


def test_masks_dir_backend(small_demo: Path, tmp_path: Path) -> None:
    d = tmp_path / "demo"
    shutil.copytree(small_demo, d)
    seg = np.load(d / GT_DIR / "seg.npz")["seg"]
    (d / "masks").mkdir()
    for i in range(len(seg)):
        lab = np.where(seg[i] == 2, 7, np.where(seg[i] == 3, 9, 0)).astype(np.uint8)
        Image.fromarray(lab).save(d / "masks" / f"{i:06d}.png")
    demo = load_demo(d)
    segm = OBJECT_SEGMENTERS.get("masks-dir")(PerceptionConfig().objects, demo)
    table = _obs(demo, 0).table
    for i in range(3):
        obs = _obs(demo, i, table)
        segm.step(obs, HandFrame(None, np.zeros(obs.depth.shape, bool), 0.0, 0))
    tracks = segm.finish()
    assert sorted(t.name for t in tracks) == ["mask_7", "mask_9"]
    src = next(t for t in tracks if t.name == "mask_7")
    assert np.array_equal(src.masks[1], seg[1] == 2)
    assert np.allclose(src.T_world_obj[2][:3, 3], 0.0, atol=0.005)
    with pytest.raises(VilError, match="masks/"):
        OBJECT_SEGMENTERS.get("masks-dir")(PerceptionConfig().objects, load_demo(small_demo))


def test_geometric_segmenter_finds_two_objects(small_demo: Path) -> None:
    demo = load_demo(small_demo)
    seg = np.load(small_demo / GT_DIR / "seg.npz")["seg"]
    segm = OBJECT_SEGMENTERS.get("geometric")(PerceptionConfig().objects, demo)
    table = _obs(demo, 0).table
    cfg = PerceptionConfig().hand
    samples = [(o.rgb, o.points_world) for o in (_obs(demo, k, table) for k in np.linspace(0, demo.n_frames - 1, 6).astype(int))]
    cfg = dataclasses.replace(cfg, skin_rgb=calibrate_skin(samples, table, cfg))
    for i in range(3):
        obs = _obs(demo, i, table)
        hand = skin_mask(obs.rgb, obs.points_world, table, cfg)
        segm.step(obs, HandFrame(None, hand, 0.0, int(hand.sum())))
    tracks = segm.finish()
    assert len(tracks) == 2
    ious = []
    for t in tracks:
        m = t.masks[2]
        ious.append(max((m & (seg[2] == k)).sum() / max(1, (m | (seg[2] == k)).sum()) for k in (2, 3)))
    assert min(ious) > 0.75
