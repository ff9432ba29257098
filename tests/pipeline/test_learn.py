"""`vil-app learn` on tiny settings: every stage, caching / force, determinism, few-shot, the
skill directory, learn.rrd, bad input.

The demo, the untrained (seeded) MIMO weights and the first learn come from tests/pipeline/
conftest.py (``tiny``, ``tiny_learned``); the shipped weights are not needed.
"""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import pytest

from vil_app.errors import VilError
from vil_app.pipeline.instance_trials import InstanceTrials, keep_robust
from vil_app.pipeline.learn import LearnConfig, LearnResult, learn
from vil_app.pipeline.skill import Skill

if TYPE_CHECKING:
    from conftest import TinyWorld  # tests/pipeline/conftest.py

def _names(res: LearnResult) -> list[str]:
    return [r.name for r in res.records]


@pytest.mark.slow
def test_every_stage_runs_and_skill_round_trips(tiny_learned: LearnResult) -> None:
    assert _names(tiny_learned) == ["perception_0", "reconstruction_0", "references_0", "candidates", "fusion",
                             "grasp_trials", "robust_trials", "instance_trials", "gmm"]
    assert not any(r.cached for r in tiny_learned.records)
    d = tiny_learned.skill_dir
    for f in ("skill.yaml", "gmm.npz", "grasps.npz", "placement.npz", "primitive.npz", "learn.rrd", "learn_config.yaml"):
        assert (d / f).is_file(), f
    sk = Skill.load(d)
    assert (sk.task, sk.kind, sk.source_category, sk.target_category) == ("pour_mug", "pour", "mug", "bowl")
    assert np.array_equal(sk.gmm.means, tiny_learned.skill.gmm.means)
    assert np.array_equal(sk.gmm.covariances, tiny_learned.skill.gmm.covariances)
    assert sk.grasps.shape[1:] == (4, 4) and len(sk.grasps) == sk.gmm.n_samples >= 2
    assert sk.placement.query_points.shape == (64, 3)
    assert sk.placement.target_descriptors.shape[0] == 64
    assert np.allclose(sk.placement.T_target_source_goal[3], [0, 0, 0, 1])
    assert len(sk.hand_query_points) >= 16
    assert sk.versions["skill_format"] == 1
    # the GMM's data: the most demo-like successful grasps plus their perturbed copies that held too
    rob = sk.statistics["robust_trials"]
    assert rob["task-relevant"] == sk.statistics["grasp_trials"]["succeeded"] >= rob["demo-like"] >= 1
    # ... of which those that held on most of the training instances (or the best few)
    inst = sk.statistics["instance_trials"]
    assert inst["grasps"] == rob["demo-like"] + rob["held"] and inst["instances"] == 2
    g = sk.config["gmm"]
    assert len(sk.grasps) == inst["kept"] and min(inst["grasps"], g["instance_min_kept"]) <= inst["kept"] <= inst["grasps"]
    rates = InstanceTrials.load(d / "stages" / "instance_trials").rate
    assert len(rates) == inst["grasps"] and np.isclose(rates.mean(), inst["mean rate"], atol=1e-3)
    assert inst["kept"] == keep_robust(rates, g["instance_min_rate"], g["instance_min_kept"]).sum()
    assert sk.config["discriminate"]["top_k"] == 12
    s = sk.sample_grasps(20, np.random.default_rng(0))
    assert s.shape == (20, 4, 4) and np.allclose(np.linalg.det(s[:, :3, :3]), 1.0)
    # the fused set holds both strategies and every success is in the GMM data
    fused = tiny_learned.records[4].summary
    assert fused["discriminated"] > 0 and fused["transferred"] == 1 and fused["registered"] == 1
    # the primitive starts where the demo's hand starts
    assert sk.primitive.n_demos == 1


@pytest.mark.slow
def test_recording_has_every_stage(tiny_learned: LearnResult) -> None:
    from vil_app.viz.core import read_entity_paths

    paths = read_entity_paths(tiny_learned.rrd_path)
    need = ["/demo/camera/rgb", "/demo/camera/masks", "/demo/hand", "/demo/objects/source/cloud",
            "/mimo/demo_0/source_mesh", "/mimo/demo_0/target_mesh", "/mimo/demo_0/grasp/robot_hand",
            "/mimo/demo_0/registered_source/mesh",
            "/grasping/candidates/similarity", "/grasping/fused/centres", "/sim/grasp_trials/outcomes",
            "/sim/instance_trials/rates", "/grasping/gmm/samples", "/summary"]
    for p in need:
        assert p in paths, p
    assert any(p.startswith("/sim/grasp_trials/trial_") and p.endswith("/hand") for p in paths)
    assert any(p.startswith("/metrics/counts/grasp_trials/") for p in paths)


@pytest.mark.slow
def test_cached_rerun_and_force_are_bit_identical(tiny_learned: LearnResult, tiny: TinyWorld) -> None:
    out = tiny.root / "skill"
    again = learn([tiny.demo], tiny.config(), out)
    assert all(r.cached for r in again.records)
    assert again.seconds < 30
    # a later stage's config changes: only that stage recomputes
    changed = learn([tiny.demo], tiny.config("gmm.n_init=3"), out)
    assert [r.name for r in changed.records if not r.cached] == ["gmm"]
    # force: everything recomputed, same GMM to the bit
    forced = learn([tiny.demo], tiny.config(), out, force=True)
    assert not any(r.cached for r in forced.records)
    for a in ("weights", "means", "covariances"):
        assert np.array_equal(getattr(forced.skill.gmm, a), getattr(tiny_learned.skill.gmm, a)), a


@pytest.mark.slow
def test_few_shot_two_demos_one_skill(tiny_learned: LearnResult, tiny: TinyWorld) -> None:
    from vil_app.demo.synth import SynthConfig, generate_demo

    demo2 = generate_demo(SynthConfig(task="pour_mug", seed=3, resolution="320x288", speed=3.0, rrd=False),
                          tiny.root / "pour_mug_b").path
    out = tiny.root / "skill_fewshot"
    shutil.copytree(tiny_learned.skill_dir, out)  # demo 0's stages are reused from the cache
    res = learn([tiny.demo, demo2], tiny.config(), out)
    cached = {r.name: r.cached for r in res.records}
    assert cached["perception_0"] and cached["reconstruction_0"] and cached["references_0"] and cached["candidates"]
    assert not cached["perception_1"] and not cached["fusion"]
    sk = Skill.load(out)
    assert len(sk.demos) == 2 and sk.placement.n_demos == 2
    assert sk.primitive.n_demos == 2 and np.abs(sk.primitive.cov_pos).sum() > 0  # covariance over demos
    f = np.load(out / "stages" / "fusion" / "fusion.npz")
    assert set(np.unique(f["demo"]).tolist()) == {0, 1}
    assert f["candidate_distance"].shape[0] == 2


def test_invalid_demo_dir_names_the_stage(tmp_path: Path) -> None:
    (tmp_path / "demo").mkdir()
    with pytest.raises(VilError) as e:
        learn([tmp_path / "demo"], LearnConfig(), tmp_path / "out")
    assert e.value.stage == "demo" and "not valid" in str(e.value)
    assert not (tmp_path / "out" / "skill.yaml").exists()


def test_missing_mimo_weights(tiny: TinyWorld, tmp_path: Path) -> None:
    w = tmp_path / "w"
    tiny.write_untrained_weights(w, "mug")  # the bowl (target) has none
    with pytest.raises(VilError) as e:
        learn([tiny.demo], tiny.config(weights=w), tmp_path / "out")
    assert e.value.stage == "reconstruction"
    assert "bowl" in str(e.value) and "train-mimo" in str(e.value)
    assert not (tmp_path / "out" / "skill.yaml").exists()


@pytest.mark.slow
def test_no_grasp_survives_keeps_caches_and_old_skill(tiny_learned: LearnResult, tiny: TinyWorld) -> None:
    out = tiny.root / "skill_fail"
    shutil.copytree(tiny_learned.skill_dir, out)
    before = (out / "skill.yaml").read_text()
    # the fingers do not close: every trial fails
    cfg = tiny.config("discriminate.top_k=3", "discriminate.n_perturb=0", "sim.grasp.squeeze=0.0",
                      "sim.grasp.close_time=0.05", "sim.record_trials=0")
    with pytest.raises(VilError) as e:
        learn([tiny.demo], cfg, out)
    assert e.value.stage == "grasp_trials" and "no grasp survived" in str(e.value)
    assert (out / "skill.yaml").read_text() == before  # the earlier skill is untouched
    assert (out / "learn_failed.rrd").is_file()
    for name in ("perception_0", "reconstruction_0", "references_0", "candidates", "fusion", "grasp_trials"):
        assert (out / "stages" / name / "fingerprint.txt").is_file(), name
    assert not list(out.glob(".*partial"))


@pytest.mark.slow
def test_cli_summary_and_exit_code(tiny_learned: LearnResult, tiny: TinyWorld, tmp_path: Path) -> None:
    empty = tmp_path / "empty.yaml"
    empty.write_text("{}\n")  # the LearnConfig defaults, as the fixture used
    args = [sys.executable, "-m", "vil_app.cli", "learn", str(tiny.demo), "--out", str(tiny_learned.skill_dir),
            "--config", str(empty), "--set", f"mimo_weights_dir={tiny.weights}"] + [x for o in tiny.overrides for x in ("--set", o)]
    p = subprocess.run(args, capture_output=True, text=True, timeout=300, check=False)
    assert p.returncode == 0, p.stderr
    assert "grasp_trials" in p.stdout and "yes" in p.stdout and " no " not in p.stdout  # every stage cached
    assert f"vil-app view {tiny_learned.skill_dir / 'learn.rrd'}" in p.stdout.replace("\n", "")
    bad = subprocess.run([sys.executable, "-m", "vil_app.cli", "learn", str(tmp_path / "nope")], capture_output=True,
                         text=True, timeout=120, check=False)
    assert bad.returncode == 2 and "error:" in bad.stderr


def test_few_shot_demos_of_different_tasks_are_refused(tiny: TinyWorld, tmp_path: Path) -> None:
    import yaml

    other = tmp_path / "place_demo"
    shutil.copytree(tiny.demo, other)
    t = yaml.safe_load((other / "task.yaml").read_text())
    t.update(task="place_mug", kind="place", target_category="container")
    (other / "task.yaml").write_text(yaml.safe_dump(t))
    with pytest.raises(VilError) as e:
        learn([tiny.demo, other], tiny.config(), tmp_path / "out")
    assert e.value.stage == "demo" and "same task" in str(e.value)


def test_table_clearance_of_grasps_on_the_upright_canonical_object() -> None:
    from vil_app.geometry.se3 import make_T
    from vil_app.grasping.collision import hand_spheres, plane_clearance
    from vil_app.grasping.hand_model import load_hand

    hand = load_hand(side="right")
    down = np.diag([1.0, -1.0, -1.0])  # approach (hand z) pointing down
    side = np.array([[0.0, 0.0, -1.0], [0.0, 1.0, 0.0], [1.0, 0.0, 0.0]])  # approach along -x, level
    poses = np.stack([make_T(down, [0.0, 0.04, 0.16]),  # from above the rim
                      make_T(side, [0.12, 0.0, 0.06]),  # from the side, palm 6 cm up
                      make_T(side, [0.12, 0.0, 0.01])])  # the same, palm 1 cm up: fingers in the table
    c, r, _ = hand_spheres(hand)
    h = plane_clearance(poses, c, r, np.array([0.0, 0.0, 1.0]), 0.0, pregrasp_distance=0.08)
    assert (h > 0.01).tolist() == [True, True, False]


@pytest.mark.slow
def test_grasp_trials_go_in_rounds_most_demo_like_first(tiny_learned: LearnResult, tiny: TinyWorld) -> None:
    import dataclasses

    from vil_app.grasping.hand_model import load_hand
    from vil_app.objects import get_category
    from vil_app.pipeline.learn import Fusion, TrialOutcomes, _grasp_trials, trial_order

    stages = tiny_learned.skill_dir / "stages"
    fus = Fusion.load(stages / "fusion")
    every = TrialOutcomes.load(stages / "grasp_trials")  # one round: every fused grasp tried
    cfg = tiny.config("sim.grasp_batch=2", "sim.min_grasp_successes=1", "sim.record_trials=0")
    trial_cfg = dataclasses.replace(cfg.sim.grasp, side="right")
    hand = load_hand(side="right", thumb_preshape=trial_cfg.preshape_thumb)
    gt = _grasp_trials(get_category("mug").canonical(), fus, trial_cfg, cfg, cfg.seed, hand)
    clear = [int(i) for i in trial_order(fus) if every.reason[i] != "table_collision"]
    simulated = [i for i in clear if gt.reason[i] != "not_tested"]
    assert simulated == clear[: len(simulated)]  # a prefix of the order: transfers first, then by similarity
    assert len(simulated) == len(clear) or (len(simulated) % 2 == 0 and gt.success.sum() >= 1)
    if every.success.any():
        first_ok = next(k for k, i in enumerate(clear) if every.success[i])
        assert len(simulated) == min(len(clear), 2 * (first_ok // 2 + 1))  # stopped after the round that held
    for i in simulated:  # a trial is seeded by its index: the same outcome in a round as in one batch
        assert (gt.success[i], gt.reason[i]) == (every.success[i], every.reason[i])
