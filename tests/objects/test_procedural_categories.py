"""Procedural object categories: validity, keypoints, splits, determinism, part labels."""

from __future__ import annotations

import time

import numpy as np
import pytest

from vil_app.errors import VilError
from vil_app.objects import CATEGORIES, SPLITS, get_category
from vil_app.objects.procedural import instance_seed, surface_distance

CATS = ("mug", "bowl", "bottle", "container")
N = 50

EXPECTED_KEYPOINT_PARTS = {
    "mug": {"handle_centre": "handle", "rim_near_handle": "rim", "rim_opposite_handle": "rim",
            "base_centre": "base"},
    "bowl": {"rim_px": "rim", "rim_nx": "rim", "base_centre": "base", "inner_bottom": "base"},
    "bottle": {"neck_top": "neck", "neck_centre": "neck", "cap_top": "cap", "shoulder": "shoulder",
               "body_side": "body", "base_centre": "base"},
    "container": {"rim_px": "rim", "rim_corner_nn": "rim", "floor_centre": "floor"},
}


def test_registry_has_the_four_categories() -> None:
    assert set(CATS) <= set(CATEGORIES.names())
    with pytest.raises(VilError, match="known: .*mug"):
        get_category("teapot")


@pytest.mark.parametrize("cat", CATS)
@pytest.mark.parametrize("split", SPLITS)
def test_instances_valid_and_keypoints_on_surface(cat: str, split: str) -> None:
    c = get_category(cat)
    t0 = time.perf_counter()
    insts = [c.sample(split, i) for i in range(N)]
    per_instance = (time.perf_counter() - t0) / N
    assert per_instance < 0.05, f"{cat} takes {per_instance * 1e3:.1f} ms per instance"
    for o in insts:
        m = o.mesh
        assert m.is_watertight and m.is_winding_consistent, o.name
        assert m.body_count == 1, o.name
        assert m.volume > 0, o.name
        assert len(m.faces) <= 5200, (o.name, len(m.faces))
        assert abs(m.bounds[0, 2]) < 1e-6, "base on z = 0"
        assert 0.03 < m.extents.max() < 0.40, "real-world size in metres"
        base = m.vertices[m.vertices[:, 2] < 1e-4]
        assert np.allclose(0.5 * (base[:, :2].min(0) + base[:, :2].max(0)), 0.0, atol=2e-3), "origin at base centre"
        np.testing.assert_allclose(o.principal_axis, [0.0, 0.0, 1.0])
        assert set(c.KEYPOINT_NAMES) == set(o.keypoints)
        kp = np.stack(list(o.keypoints.values()))
        d = surface_distance(m, kp)
        assert d.max() < 0.005, dict(zip(o.keypoints, d))
        assert o.split == split and o.category == cat


@pytest.mark.parametrize("cat", CATS)
def test_deterministic_by_split_and_index(cat: str) -> None:
    c = get_category(cat)
    a, b = c.sample("test", 3), c.sample("test", 3)
    assert a.params == b.params and a.seed == b.seed
    np.testing.assert_array_equal(a.mesh.vertices, b.mesh.vertices)
    np.testing.assert_array_equal(a.mesh.faces, b.mesh.faces)
    assert c.sample("test", 4).params != a.params
    assert c.sample("train", 3).params != a.params


@pytest.mark.parametrize("cat", CATS)
def test_train_test_disjoint_same_ranges_ood_outside(cat: str) -> None:
    c = get_category(cat)
    seeds = {s: {instance_seed(cat, s, i) for i in range(500)} for s in SPLITS}
    assert not seeds["train"] & seeds["test"] and not seeds["train"] & seeds["ood"]
    train = [c.sample_params("train", i)[0] for i in range(200)]
    test = [c.sample_params("test", i)[0] for i in range(200)]
    ood = [c.sample_params("ood", i)[0] for i in range(200)]
    for p in train + test:
        assert all(c.PARAMS[k].contains(v) for k, v in p.items())
    for p in ood:
        outside = [k for k, v in p.items() if not c.PARAMS[k].contains(v)]
        assert outside, "every ood instance has a parameter outside the training range"
        for k in outside:
            spec = c.PARAMS[k]
            assert spec.ood_lo <= p[k] <= spec.ood_hi
    # same ranges: both splits cover most of every range
    for k, spec in c.PARAMS.items():
        for ps in (train, test):
            vals = np.array([p[k] for p in ps])
            assert vals.min() < spec.lo + 0.1 * (spec.hi - spec.lo)
            assert vals.max() > spec.hi - 0.1 * (spec.hi - spec.lo)


@pytest.mark.parametrize("cat", CATS)
def test_canonical_and_from_params(cat: str) -> None:
    c = get_category(cat)
    can = c.canonical()
    assert can.params == c.mean_params()
    k = next(iter(c.PARAMS))
    spec = c.PARAMS[k]
    o = c.from_params({k: spec.hi})
    assert o.params[k] == spec.hi and o.mesh.is_watertight
    with pytest.raises(VilError, match="unknown"):
        c.from_params({"no_such_param": 1.0})


@pytest.mark.parametrize("cat", CATS)
def test_part_labels(cat: str) -> None:
    c = get_category(cat)
    for split, i in (("train", 0), ("test", 7), ("ood", 2)):
        o = c.sample(split, i)
        names = list(EXPECTED_KEYPOINT_PARTS[cat])
        labels = o.part_labels(np.stack([o.keypoints[n] for n in names]))
        assert dict(zip(names, labels)) == EXPECTED_KEYPOINT_PARTS[cat], o.name
        surf_labels = o.part_labels(o.mesh.sample(2000, seed=1))
        assert set(surf_labels) == set(c.PART_NAMES), (o.name, set(surf_labels))
        far = o.part_labels(np.array([[0.0, 0.0, o.mesh.bounds[1, 2] + 0.05], [1.0, 1.0, 1.0]]))
        assert list(far) == ["none", "none"]


def test_mug_handle_towards_plus_x_and_handle_labels_localised() -> None:
    c = get_category("mug")
    for i in range(10):
        o = c.sample("train", i)
        v = o.mesh.vertices
        far = v[np.argmax(np.linalg.norm(v[:, :2], axis=1))]
        assert far[0] > 0.05 and abs(far[1]) < 0.02
        pts = o.mesh.sample(3000, seed=2)
        lab = o.part_labels(pts)
        handle = pts[lab == "handle"]
        assert len(handle) > 50
        assert np.all(handle[:, 0] > o.params["radius"] * 0.5)
        body = pts[lab == "body"]
        assert np.all(np.linalg.norm(body[:, :2], axis=1) < o.params["radius"] * 1.2 + 0.005)


def test_bottle_neck_above_body() -> None:
    o = get_category("bottle").sample("test", 1)
    pts = o.mesh.sample(3000, seed=3)
    lab = o.part_labels(pts)
    assert pts[lab == "neck"][:, 2].min() > pts[lab == "body"][:, 2].max()
    assert np.linalg.norm(pts[lab == "neck"][:, :2], axis=1).max() < o.params["neck_radius"] + 1e-3
