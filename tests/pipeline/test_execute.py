"""`vil-app execute` end to end on tiny settings: a skill learned from the bundled pour_mug demo
with the shipped MIMO weights, one trial with the robot in SAPIEN, the report and the recording."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from vil_app.config import load_config
from vil_app.errors import VilError
from vil_app.paths import REPO_ROOT
from vil_app.pipeline.execute import ExecuteConfig, run_execute
from vil_app.pipeline.learn import LearnConfig, learn
from vil_app.viz.core import read_entity_paths

TINY_LEARN = [
    "candidates.n_candidates=40", "discriminate.top_k=12", "discriminate.n_starts=4", "discriminate.iters=20",
    "discriminate.n_perturb=2", "placement.n_starts=2", "placement.iters=10", "placement.n_queries=64",
    "sim.record_trials=1", "sim.relevance=grasp", "reconstruction.n_points=500", "gmm.k_max=2",
    "gmm.n_init=2", "gmm.robust_copies=2",
]
TINY_EXECUTE = ["trials=1", "grasp_samples=4", "use_evaluator=false", "object_transfer_iters=10",
                "object_transfer_starts=2", "grasp_transfer_iters=5", "completion_points=500"]


@pytest.fixture(scope="module")
def skill_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("exec") / "skill"
    learn([REPO_ROOT / "demos" / "pour_mug"], load_config(LearnConfig, None, TINY_LEARN), out)
    return out


@pytest.mark.slow
def test_one_trial_end_to_end(skill_dir: Path, tmp_path: Path) -> None:
    cfg = load_config(ExecuteConfig, None, TINY_EXECUTE)
    rep = run_execute(skill_dir, cfg, tmp_path / "run", progress=False)
    assert len(rep.trials) == 1
    t = rep.trials[0]
    assert t.reason  # every outcome, success or not, has a reason
    assert t.reason == "success" or not t.rearrange_success
    assert {"scene", "perception"} <= set(t.timings)
    if t.reason != "segmentation_failed":  # candidates were checked against the reconstruction and table
        # 4 sampled grasps, each with at most grasp_yaw_tries turns where the source looks symmetric
        assert 4 <= t.metrics["grasp_candidates"] <= 4 * cfg.grasp_yaw_tries
        assert 0 <= t.metrics["feasible_grasps"] <= t.metrics["grasp_candidates"]
    if "grasp_checks" in t.metrics:  # reachable candidates were tried on the reconstruction first
        assert 0 <= t.metrics["grasp_checks"] <= cfg.grasp_check.max_checks
        if "approach" in t.metrics:
            assert t.metrics["grasp_check"] in ("held", "lifted", "dropped", "not_checked")
    data = json.loads((tmp_path / "run" / "report.json").read_text())
    assert data["trials"][0]["reason"] == t.reason
    ents = read_entity_paths(tmp_path / "run" / "execute.rrd")
    if t.metrics.get("grasp_checks", 0) > 0:  # the grasps tried on the reconstruction are shown
        assert "/grasping/checked" in ents
    assert "/execute/head_camera/rgb" in ents and "/execute/head_camera/depth" in ents
    assert any(e.startswith("/execute/world/robot/") for e in ents)
    assert "/execute/world/objects/source" in ents
    if t.reason != "segmentation_failed":  # the registered source frame and the feasibility check
        assert {"/grasping/source_frame", "/grasping/feasible", "/grasping/infeasible"} <= set(ents)
    if t.reason not in ("segmentation_failed", "reconstruction_failed"):  # the target's frame and completion
        assert t.metrics["target_completion"] in ("mimo", "template")
        if "candidates_rejected" in t.metrics:  # planning got as far as the placement
            assert {"/grasping/target_frame", "/grasping/target_completion"} <= set(ents)
    if "approach" in t.metrics:  # a grasp with a whole plan was chosen
        assert "/execute/world/planned" in ents
    if t.metrics.get("in_hand", "not_visible") != "not_visible":  # the held source was located
        assert {"/execute/world/held/predicted", "/execute/world/held/located"} <= set(ents)


@pytest.mark.slow
def test_same_seed_same_outcome(skill_dir: Path, tmp_path: Path) -> None:
    cfg = load_config(ExecuteConfig, None, [*TINY_EXECUTE, "seed=3"])
    old = torch.get_num_threads()
    try:  # the process's own thread count must not matter (float sums depend on it)
        torch.set_num_threads(1)
        a = run_execute(skill_dir, cfg, tmp_path / "a", progress=False).trials[0]
        torch.set_num_threads(2)
        b = run_execute(skill_dir, cfg, tmp_path / "b", progress=False).trials[0]
    finally:
        torch.set_num_threads(old)
    assert (a.grasp_success, a.rearrange_success, a.reason) == (b.grasp_success, b.rearrange_success, b.reason)
    # torch's thread count is pinned per trial: the chosen grasp (and its loss) is the same too
    assert a.metrics.get("grasp_descriptor_loss") == b.metrics.get("grasp_descriptor_loss")
    assert a.metrics.get("grasp_checks") == b.metrics.get("grasp_checks")


def test_unknown_robot_and_missing_skill(tmp_path: Path) -> None:
    with pytest.raises(VilError, match="does not exist"):
        run_execute(tmp_path / "no_skill", ExecuteConfig(), tmp_path / "run", progress=False)
    r = subprocess.run([sys.executable, "-m", "vil_app.cli", "execute", "--robot", "armar-x", "--skill",
                        str(tmp_path / "no_skill")], capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert "armar-de-sim" in r.stderr  # the known robots are listed


def test_unknown_start_pose_is_refused_before_anything_is_written(tmp_path: Path) -> None:
    with pytest.raises(VilError, match="ready"):
        run_execute(tmp_path / "no_skill", ExecuteConfig(keyframe="nowhere"), tmp_path / "run", progress=False)
    assert not (tmp_path / "run").exists()
    with pytest.raises(VilError, match="threads must be at least 1"):
        run_execute(tmp_path / "no_skill", ExecuteConfig(threads=0), tmp_path / "run", progress=False)
    assert not (tmp_path / "run").exists()
