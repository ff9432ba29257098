"""Grasp evaluation network: AUC, training on features, save/load, refinement through a real
(freshly initialised) MIMO field, the data cache layout, and the CLI registration."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
import trimesh

from vil_app.errors import VilError
from vil_app.geometry.se3 import make_T
from vil_app.geometry.se3 import rotvec_to_matrix
from vil_app.grasping.evaluator import (
    EvaluatorNetConfig,
    EvaluatorTrainConfig,
    geometry_features,
    load_evaluator,
    roc_auc,
    train_on_features,
)
from vil_app.grasping.evaluator_data import (
    EvaluatorDataConfig,
    data_key,
    n_instances,
    parse_instances,
    perturb_poses,
)
from vil_app.grasping.hand_model import load_hand
from vil_app.mimo.field import MimoField
from vil_app.mimo.model import MimoNet, ModelConfig


def test_roc_auc() -> None:
    y = np.array([0, 0, 1, 1], bool)
    assert roc_auc(np.array([0.1, 0.2, 0.8, 0.9]), y) == 1.0
    assert roc_auc(np.array([0.9, 0.8, 0.2, 0.1]), y) == 0.0
    assert roc_auc(np.array([0.5, 0.5, 0.5, 0.5]), y) == 0.5
    assert np.isnan(roc_auc(np.ones(3), np.ones(3, bool)))
    rng = np.random.default_rng(0)
    s = rng.normal(size=400)
    lab = rng.random(400) < 0.5
    from itertools import product

    pos, neg = s[lab], s[~lab]
    brute = np.mean([(a > b) + 0.5 * (a == b) for a, b in product(pos, neg)])
    assert roc_auc(s, lab) == pytest.approx(brute)


def _toy_problem(field: MimoField, n: int, seed: int):  # type: ignore[no-untyped-def]
    """Grasps around a cylinder; success = the palm centre within 4 cm of the cylinder axis and
    the approach axis pointing at it (a geometric rule the descriptors can express)."""
    rng = np.random.default_rng(seed)
    mesh = trimesh.creation.cylinder(radius=0.025, height=0.12, sections=40)
    pts, _ = trimesh.sample.sample_surface(mesh, 600, seed=seed)
    poses = np.zeros((n, 4, 4))
    labels = np.zeros(n, bool)
    for i in range(n):
        phi = rng.uniform(0, 2 * np.pi)
        r = rng.uniform(0.03, 0.09)
        zdir = -np.array([np.cos(phi), np.sin(phi), 0.0])
        tilt = rng.normal(0, 0.6)
        zdir = zdir * np.cos(tilt) + np.array([0, 0, 1.0]) * np.sin(tilt)
        y = np.array([0, 0, 1.0]) - zdir * zdir[2]
        y /= np.linalg.norm(y)
        R = np.stack([np.cross(y, zdir), y, zdir], axis=1)
        p = np.array([np.cos(phi), np.sin(phi), 0.0]) * r + np.array([0, 0, rng.uniform(-0.04, 0.04)])
        poses[i] = make_T(R, p)
        labels[i] = r < 0.055 and abs(tilt) < 0.5
    return np.asarray(pts), poses, labels


@pytest.fixture(scope="module")
def toy():  # type: ignore[no-untyped-def]
    torch.manual_seed(0)
    field = MimoField(MimoNet(ModelConfig()), "test", "mimo4")
    hand = load_hand()
    pts, poses, labels = _toy_problem(field, 360, 0)
    lat = field.encode(pts)
    feats = np.concatenate([field.pose_descriptor(lat, poses[s : s + 60], hand.keypoints) for s in range(0, 360, 60)])
    geo = geometry_features(poses, hand.keypoints, pts)
    return field, hand, lat, poses, labels, feats, pts, geo


def test_geometry_features_are_pose_invariant_and_exact() -> None:
    """Moving object and grasps together leaves the geometry unchanged; each keypoint's offset
    is the vector to its nearest cloud point, in the hand frame."""
    rng = np.random.default_rng(3)
    kp = load_hand().keypoints
    cloud = rng.normal(scale=0.04, size=(500, 3))
    poses = np.stack([make_T(rotvec_to_matrix(rng.normal(size=3)), rng.normal(scale=0.05, size=3)) for _ in range(7)])
    g = geometry_features(poses, kp, cloud)
    K = len(kp)
    assert g.shape == (7, 4 * K + 3)
    M = make_T(rotvec_to_matrix(np.array([0.3, -1.2, 2.0])), np.array([0.7, -0.4, 0.9]))
    g2 = geometry_features(M[None] @ poses, kp, cloud @ M[:3, :3].T + M[:3, 3])
    np.testing.assert_allclose(g2, g, atol=2e-5)
    X = kp @ poses[2][:3, :3].T + poses[2][:3, 3]
    j = np.argmin(np.linalg.norm(X[:, None] - cloud[None], axis=2), axis=1)
    np.testing.assert_allclose(g[2, : 3 * K].reshape(K, 3), (cloud[j] - X) @ poses[2][:3, :3], atol=1e-5)
    np.testing.assert_allclose(g[2, 3 * K : 4 * K], np.linalg.norm(cloud[j] - X, axis=1), atol=1e-5)
    np.testing.assert_allclose(g[2, 4 * K :], (cloud.mean(0) - poses[2][:3, 3]) @ poses[2][:3, :3], atol=1e-5)


def test_train_predict_save_load(toy, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    field, hand, lat, poses, labels, feats, pts, geo = toy
    holdout = np.arange(len(labels)) % 5 == 0
    cfg = EvaluatorTrainConfig(net=EvaluatorNetConfig(reduce_dim=8, hidden=(64,)), epochs=25, batch=64, lr=3e-3)
    with pytest.raises(VilError, match="geometry features"):
        train_on_features(feats, labels, holdout, hand.keypoints, cfg)
    res = train_on_features(feats, labels, holdout, hand.keypoints, cfg, geometry=geo)
    assert res.metrics["holdout_auc"] > 0.85, res.metrics
    assert res.metrics["n_holdout"] == int(holdout.sum())
    # With a validation split the epoch is picked on it, never on the held-out grasps.
    val = np.arange(len(labels)) % 5 == 1
    groups = np.where(np.arange(len(labels)) % 2 == 0, "even", "odd")
    res_v = train_on_features(feats, labels, holdout, hand.keypoints, cfg, val=val, geometry=geo, groups=groups)
    assert res_v.metrics["n_val"] == int(val.sum())
    p_v = res_v.evaluator.predict(field, lat, poses[holdout], pts)
    for g in ("even", "odd"):  # the held-out AUC of each group is that of its own grasps
        m = groups[holdout] == g
        assert res_v.metrics[f"holdout_auc_{g}"] == pytest.approx(roc_auc(p_v[m], labels[holdout][m]), abs=1e-6)
    assert res_v.metrics["n_train"] == len(labels) - int(val.sum()) - int(holdout.sum())
    assert res_v.metrics["holdout_auc"] > 0.8
    ev = res.evaluator
    p = ev.predict(field, lat, poses[holdout], pts)
    assert roc_auc(p, labels[holdout]) == pytest.approx(res.metrics["holdout_auc"], abs=1e-6)
    with pytest.raises(VilError, match="object cloud"):
        ev.predict(field, lat, poses[:2], None)
    path = tmp_path / "ev.pt"
    ev.save(path)
    back = load_evaluator(path)
    np.testing.assert_allclose(back.predict(field, lat, poses[:20], pts), ev.predict(field, lat, poses[:20], pts), atol=1e-6)
    with pytest.raises(VilError, match="no grasp evaluator"):
        load_evaluator(tmp_path / "missing.pt")
    # Refinement climbs the evaluator from a failing grasp.
    probs = ev.predict(field, lat, poses, pts)
    i = int(np.argmin(np.where(labels, 1.0, probs) + np.where(probs > 0.05, 0.0, 1.0)))
    r = ev.refine(poses[i], field, lat, pts, lr=3e-3, xi=0.9, max_iters=40)
    assert r.p_final > r.p_initial
    assert r.iters > 0
    np.testing.assert_allclose(r.T[:3, :3] @ r.T[:3, :3].T, np.eye(3), atol=1e-9)
    # the probability refine reports is the one predict gives for the refined pose
    assert float(ev.predict(field, lat, r.T[None], pts)[0]) == pytest.approx(r.p_final, abs=2e-3)
    # Already good enough: nothing to do.
    j = int(np.argmax(probs))
    done = ev.refine(poses[j], field, lat, pts, xi=min(0.9, float(probs[j]) - 1e-6))
    assert done.iters == 0 and np.array_equal(done.T, poses[j])


def test_descriptors_only_evaluator(toy, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    """Without geometry features the net needs no cloud, and saves and loads as such."""
    field, hand, lat, poses, labels, feats, _, _ = toy
    holdout = np.arange(len(labels)) % 5 == 0
    cfg = EvaluatorTrainConfig(net=EvaluatorNetConfig(reduce_dim=8, hidden=(64,), geometry=False), epochs=25,
                               batch=64, lr=3e-3)
    ev = train_on_features(feats, labels, holdout, hand.keypoints, cfg).evaluator
    ev.save(tmp_path / "ev.pt")
    back = load_evaluator(tmp_path / "ev.pt")
    assert not back.net.cfg.geometry
    np.testing.assert_allclose(back.predict(field, lat, poses[:5], None), ev.predict(field, lat, poses[:5], None), atol=1e-6)


def test_train_needs_both_classes(toy) -> None:  # type: ignore[no-untyped-def]
    _, hand, _, _, _, feats, _, geo = toy
    with pytest.raises(VilError, match="successful and failed"):
        train_on_features(feats[:10], np.ones(10, bool), np.zeros(10, bool), hand.keypoints, geometry=geo[:10])


def test_data_config_and_perturbation() -> None:
    a = EvaluatorDataConfig(instances_per_category=10)
    b = EvaluatorDataConfig(instances_per_category=99)
    assert data_key(a) == data_key(b)  # more instances extend the same cache
    assert data_key(a) == data_key(EvaluatorDataConfig(categories=("mug",)))  # so do categories
    assert data_key(a) != data_key(EvaluatorDataConfig(grasps_per_instance=7))
    c = EvaluatorDataConfig(instances_per_category=120, instances_by_category=(("bowl", 20),))
    assert data_key(c) == data_key(a)
    assert (n_instances(c, "mug"), n_instances(c, "bowl")) == (120, 20)
    assert parse_instances("120,bowl=20,container=20") == (120, (("bowl", 20), ("container", 20)))
    assert parse_instances("35") == (35, ())
    with pytest.raises(VilError, match="--instances"):
        parse_instances("many")
    T = np.repeat(np.eye(4)[None], 100, 0)
    P = perturb_poses(T, np.random.default_rng(0), (0.01, 0.03), (10.0, 30.0))
    d = np.linalg.norm(P[:, :3, 3], axis=1)
    assert d.min() >= 0.01 - 1e-12 and d.max() <= 0.03 + 1e-12
    ang = np.degrees(np.arccos(np.clip((np.trace(P[:, :3, :3], axis1=1, axis2=2) - 1) / 2, -1, 1)))
    assert ang.min() >= 10.0 - 1e-6 and ang.max() <= 30.0 + 1e-6


def test_cli_registered() -> None:
    from typer.testing import CliRunner

    from vil_app.cli import app

    res = CliRunner().invoke(app, ["train-evaluator", "--help"])
    assert res.exit_code == 0
    assert "--ship" in res.output and "--instances" in res.output


@pytest.mark.slow
def test_generate_and_train_end_to_end(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Real grasp trials on two mug instances (cached in a temporary user cache), features from a
    fresh MIMO field, training, and the resume: a second run runs no trial."""
    from vil_app.grasping.antipodal import AntipodalConfig
    from vil_app.grasping.evaluator import train_evaluator
    from vil_app.grasping.evaluator_data import data_dir, load_evaluator_data

    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))
    torch.manual_seed(0)
    field = MimoField(MimoNet(ModelConfig()), "mug", "mimo4")
    dcfg = EvaluatorDataConfig(categories=("mug",), instances_per_category=2, grasps_per_instance=8,
                               sampler=AntipodalConfig(n_candidates=16, n_surface_points=300, max_rounds=4))
    tcfg = EvaluatorTrainConfig(net=EvaluatorNetConfig(reduce_dim=4, hidden=(16,)), epochs=3, holdout_every=2,
                                n_points=400, validate=False)
    hand = load_hand()
    res = train_evaluator(dcfg, tcfg, {"mug": field}, hand.keypoints, generate=True)
    d = data_dir(dcfg)
    assert str(d).startswith(str(tmp_path))
    assert sorted(p.name for p in d.glob("mug_*.npz")) == ["mug_0000.npz", "mug_0001.npz"]
    data = load_evaluator_data(dcfg)
    assert len(data.labels) == 16 and set(data.reasons) <= {
        "success", "collision_at_approach", "no_contact", "slipped_during_lift", "dropped_during_shake", "dropped_during_hold"}
    assert res.metrics["n_train"] == 8 and res.metrics["n_holdout"] == 8
    assert len(list((d / "features").glob("*.npz"))) == 2
    before = {p: p.stat().st_mtime_ns for p in d.glob("mug_*.npz")}
    again = train_evaluator(dcfg, tcfg, {"mug": field}, hand.keypoints, generate=True)
    assert {p: p.stat().st_mtime_ns for p in d.glob("mug_*.npz")} == before
    np.testing.assert_allclose(again.metrics["train_auc"], res.metrics["train_auc"])
    with pytest.raises(VilError, match="no MIMO field"):
        train_evaluator(dcfg, tcfg, {}, hand.keypoints, generate=False)
    # The evaluator refuses a MIMO model it was not trained on.
    cloud = np.random.default_rng(0).normal(size=(200, 3)) * 0.04
    lat = field.encode(cloud)
    assert res.evaluator.predict(field, lat, data.poses[:2], cloud).shape == (2,)
    other = MimoField(MimoNet(ModelConfig()), "mug", "mimo4")
    with pytest.raises(VilError, match="another mug MIMO model"):
        res.evaluator.predict(other, other.encode(cloud), data.poses[:2], cloud)
    bottle = MimoField(MimoNet(ModelConfig()), "bottle", "mimo4")
    with pytest.raises(VilError, match="category 'bottle'"):
        res.evaluator.predict(bottle, lat, data.poses[:2], cloud)


def test_feature_cache_is_keyed_by_the_weights(tmp_path: Path) -> None:
    """Features cached for one MIMO network are not reused for another one."""
    from vil_app.grasping.evaluator import build_features
    from vil_app.grasping.evaluator_data import LabelledGrasps

    data = LabelledGrasps(np.array(["mug", "mug"]), np.array([0, 0]), np.stack([np.eye(4)] * 2),
                          np.array([True, False]), np.array(["success", "no_contact"]))
    kp = np.random.default_rng(0).normal(scale=0.02, size=(5, 3))
    feats = []
    for seed in (0, 1):
        torch.manual_seed(seed)
        fields = {"mug": MimoField(MimoNet(ModelConfig(local_to="heads", fourier=seed)), "mug", "mimo4")}
        feats.append(build_features(data, fields, kp, 200, 0, cache=tmp_path))
    assert feats[0].shape[-1] != feats[1].shape[-1]
    assert len(list(tmp_path.glob("mug_0000_mimo4_*.npz"))) == 2
