"""Skill directory save/load round trip and version checks (no pipeline run)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml

from vil_app.errors import VilError
from vil_app.geometry.se3 import make_T, random_rotation
from vil_app.grasping.rgmm import fit
from vil_app.motion.vmp import VMP
from vil_app.pipeline.skill import SKILL_FORMAT_VERSION, PlacementReference, Skill


def _skill() -> Skill:
    rng = np.random.default_rng(0)
    grasps = np.stack([make_T(random_rotation(rng), rng.normal(scale=0.02, size=3)) for _ in range(12)])
    traj = np.stack([make_T(np.eye(3), [0.01 * i, 0.0, 0.2]) for i in range(20)])
    pl = PlacementReference(
        T_target_keypoint=make_T(np.eye(3), [0, 0, 0.1]), T_target_source_goal=make_T(random_rotation(rng), [0, 0, 0.2]),
        query_points=rng.normal(size=(16, 3)), target_descriptors=rng.random((16, 8)),
        source_descriptors=rng.random((16, 8)), target_cloud=rng.random((50, 3)), source_cloud=rng.random((50, 3)),
    )
    return Skill(task="pour_mug", kind="pour", source_category="mug", target_category="bowl", hand_side="right",
                 mimo_variant="mimo4", demos=("demos/pour_mug",), gmm=fit(grasps, (1, 2), seed=0), grasps=grasps,
                 hand_query_points=rng.normal(size=(10, 3)), canonical_cloud=rng.random((40, 3)), placement=pl,
                 primitive=VMP.fit([traj]), grasp_phase=0.6, config={"seed": 0}, versions={"vil_app": "x"},
                 statistics={"gmm": {"grasps": np.int64(12), "seconds": np.float64(0.5)}})


def test_round_trip(tmp_path: Path) -> None:
    sk = _skill()
    sk.save(tmp_path / "s")
    back = Skill.load(tmp_path / "s")
    for a in ("weights", "means", "covariances"):
        assert np.array_equal(getattr(back.gmm, a), getattr(sk.gmm, a))
    assert np.array_equal(back.grasps, sk.grasps)
    assert np.array_equal(back.placement.target_descriptors, sk.placement.target_descriptors)
    assert np.allclose(back.placement.T_source_keypoint,
                       np.linalg.inv(sk.placement.T_target_source_goal) @ sk.placement.T_target_keypoint)
    assert np.allclose(back.primitive.rollout(10), sk.primitive.rollout(10))
    assert back.statistics["gmm"]["grasps"] == 12
    meta = yaml.safe_load((tmp_path / "s" / "skill.yaml").read_text())
    assert meta["skill_format_version"] == SKILL_FORMAT_VERSION
    assert (back.task, back.kind, back.demos) == ("pour_mug", "pour", ("demos/pour_mug",))


def test_other_version_and_missing_files(tmp_path: Path) -> None:
    sk = _skill()
    sk.save(tmp_path / "s")
    meta = yaml.safe_load((tmp_path / "s" / "skill.yaml").read_text())
    meta["skill_format_version"] = SKILL_FORMAT_VERSION + 1
    (tmp_path / "s" / "skill.yaml").write_text(yaml.safe_dump(meta))
    with pytest.raises(VilError, match="format version"):
        Skill.load(tmp_path / "s")
    (tmp_path / "s" / "gmm.npz").unlink()
    with pytest.raises(VilError, match="missing gmm.npz"):
        Skill.load(tmp_path / "s")
    with pytest.raises(VilError, match="does not exist"):
        Skill.load(tmp_path / "nothing")


def test_candidate_grasps_put_the_fitted_grasps_first() -> None:
    sk = _skill()
    G = sk.candidate_grasps(5, 4, np.random.default_rng(1))
    assert G.shape == (9, 4, 4)
    # four of the twelve fitted grasps, spread from the first to the last, then five GMM draws
    assert np.array_equal(G[0], sk.grasps[0]) and np.array_equal(G[3], sk.grasps[-1])
    assert all(any(np.array_equal(g, h) for h in sk.grasps) for g in G[:4])
    assert np.array_equal(G[4:], sk.sample_grasps(5, np.random.default_rng(1)))
    assert len(sk.candidate_grasps(0, 100, np.random.default_rng(0))) == 12  # at most all of them
    with pytest.raises(VilError, match="both 0"):
        sk.candidate_grasps(0, 0, np.random.default_rng(0))
    with pytest.raises(VilError, match=">= 0"):
        sk.candidate_grasps(-1, 2, np.random.default_rng(0))
