"""`vil-app execute` end to end on tiny settings: skills learned from the bundled pour_mug and
place_mug demos with the shipped MIMO weights, trials with the robot in SAPIEN (a place task
through the set-down and the place check), the report and the recording."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
import yaml

from vil_app.bench import get_suite, run_suite
from vil_app.bench.grasp_framework import QUICK_EXECUTE, QUICK_LEARN, QUICK_TASK, _result_key
from vil_app.bench.grasp_framework import run as bench_grasp_framework
from vil_app.config import load_config, to_dict
from vil_app.errors import VilError
from vil_app.paths import REPO_ROOT
from vil_app.pipeline.execute import ExecuteConfig, run_execute
from vil_app.pipeline.grasp_planning import CHECK_COLOURS
from vil_app.pipeline.learn import LearnConfig, learn
from vil_app.pipeline.skill import Skill
from vil_app.viz.core import read_entity_paths, read_points, read_texts

TINY_LEARN = list(QUICK_LEARN)  # the bench's --quick learns the same skill, so it reuses this one
TINY_EXECUTE = list(QUICK_EXECUTE)


@pytest.fixture(scope="module")
def skill_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("exec") / "skill"
    learn([REPO_ROOT / "demos" / QUICK_TASK], load_config(LearnConfig, None, TINY_LEARN), out)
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
        # 4 sampled grasps and (at most) 2 of the skill's, each with at most grasp_yaw_tries turns
        # where the source looks symmetric
        n = 4 + min(2, len(Skill.load(skill_dir).grasps))
        assert n <= t.metrics["grasp_candidates"] <= n * cfg.grasp_yaw_tries
        assert 0 <= t.metrics["feasible_grasps"] <= t.metrics["grasp_candidates"]
    if "grasp_checks" in t.metrics:  # reachable candidates were tried on the reconstruction first
        assert 0 <= t.metrics["grasp_checks"] <= cfg.grasp_check.max_checks
        if "approach" in t.metrics:
            assert t.metrics["grasp_check"] in ("held", "lifted", "dropped", "not_checked")
    data = json.loads((tmp_path / "run" / "report.json").read_text())
    assert data["trials"][0]["reason"] == t.reason
    if "lift_m" in t.metrics:  # the hand closed and lifted: the robot looked for a source left behind
        assert 1 <= t.metrics["grasp_attempts"] <= cfg.grasp_attempts
        assert isinstance(t.metrics["first_attempt_grasp_success"], bool)
        assert data["first_attempt_grasp_success"] == float(t.metrics["first_attempt_grasp_success"])
        # the robot's look for a source left behind, as the recording shows it
        assert read_texts(tmp_path / "run" / "execute.rrd", "/execute/left_behind")[0].startswith("attempt 1")
        # a pouring skill closes the hand to pour_squeeze, and the recording says so
        closed = read_texts(tmp_path / "run" / "execute.rrd", "/execute/close")
        assert t.metrics["squeeze"] == cfg.pour_squeeze
        assert closed[0] == f"closing to squeeze {cfg.pour_squeeze:.2f} (pour skill); evaluator off (use_evaluator false)"
        if t.metrics["grasp_attempts"] > 1:
            assert t.metrics["attempt_1"].startswith("missed")
            if not t.grasp_success and "first_failure" in t.metrics:  # the trial fails as its first grasp did
                assert t.reason == t.metrics["first_failure"] and "retry_reason" in t.metrics
    ents = read_entity_paths(tmp_path / "run" / "execute.rrd")
    if t.metrics.get("grasp_checks", 0) > 0:  # the grasps tried on the reconstruction, coloured by outcome
        # one row per grasp attempt that checked grasps; the metrics are the last attempt's
        *_, (pos, rgb) = read_points(tmp_path / "run" / "execute.rrd", "/grasping/checked")
        assert len(pos) == t.metrics["grasp_checks"]
        n_held = int(np.all(rgb == CHECK_COLOURS["held"], axis=1).sum())
        rejected = sum(v for r, v in t.metrics["candidates_rejected"].items() if r.startswith("sim_check:"))
        assert n_held + rejected == len(pos)  # each checked grasp held or was rejected for a reason
        if t.metrics.get("grasp_check") == "held":
            assert n_held >= 1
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
        said = read_texts(tmp_path / "run" / "execute.rrd", "/execute/held")
        assert f"in_hand: {t.metrics['in_hand']}: the {t.metrics['in_hand_hypothesis']} pose" in said[-1]


@pytest.mark.slow
def test_same_seed_same_outcome(skill_dir: Path, tmp_path: Path) -> None:
    # trial 1 alone (``first_trial``): a trial does not depend on the ones run before it
    cfg = load_config(ExecuteConfig, None, [*TINY_EXECUTE, "seed=3", "first_trial=1"])
    old = torch.get_num_threads()
    try:  # the process's own thread count must not matter (float sums depend on it)
        torch.set_num_threads(1)
        a = run_execute(skill_dir, cfg, tmp_path / "a", progress=False).trials[0]
        torch.set_num_threads(2)
        b = run_execute(skill_dir, cfg, tmp_path / "b", progress=False).trials[0]
    finally:
        torch.set_num_threads(old)
    assert a.index == b.index == 1
    assert (a.grasp_success, a.rearrange_success, a.reason) == (b.grasp_success, b.rearrange_success, b.reason)
    # torch's thread count is pinned per trial: the chosen grasp (and its loss) is the same too
    assert a.metrics.get("grasp_descriptor_loss") == b.metrics.get("grasp_descriptor_loss")
    assert a.metrics.get("grasp_checks") == b.metrics.get("grasp_checks")


@pytest.mark.slow
def test_bench_learn_gmm_quality_transfers_as_execution_does(skill_dir: Path) -> None:
    """`vil-app bench learn`'s GMM quality on tiny settings: 4 grasps over 2 unseen mugs, each
    transferred with execution's own transfer settings and tried in SAPIEN, parts read from the
    generator's labels."""
    from vil_app.bench.learn import gmm_quality
    from vil_app.pipeline.execute_config import transfer_config

    q = gmm_quality(skill_dir, REPO_ROOT / "demos" / QUICK_TASK, n_grasps=4, n_instances=2, seed=0, workers=1)
    assert q["demo_part"] == "handle"  # the bundled pour_mug demo grasps the handle
    assert [r["grasps"] for r in q["per_instance"]] == [2, 2]
    assert [r["instance"] for r in q["per_instance"]] == ["mug_test_0000", "mug_test_0001"]
    for r in q["per_instance"]:
        assert sum(r["parts"].values()) == r["grasps"]
    assert q["success_and_relevant"] <= min(q["grasp_success"], q["task_relevance"])
    expected = transfer_config(ExecuteConfig(), 0)
    assert q["transfer"]["grasp_iters"] == expected.grasp_iters == ExecuteConfig().grasp_transfer_iters
    assert q["transfer"]["object_starts"] == expected.object_starts


@pytest.mark.slow
def test_bench_grasp_framework_quick_resumes(skill_dir: Path, tmp_path: Path) -> None:
    out = tmp_path / "bench"
    shutil.copytree(skill_dir, out / "skills" / f"{QUICK_TASK}_mimo4")
    first = bench_grasp_framework(out, quick=True, seed=0)
    row = first["settings"]["mimo4 upright"]
    res = row[QUICK_TASK]
    assert not res["reused"] and 0.0 <= res["R"] <= res["G"] <= 1.0
    assert sum(res["failure_reasons"].values()) == round((1.0 - res["R"]) * first["trials_per_task"])
    assert row["mean"] == {"G": res["G"], "G_first_attempt": res["G_first_attempt"], "R": res["R"]}
    assert res["G_first_attempt"] <= res["G"]  # the robot let go of no source it held
    # the quick learn is the tests' tiny learn: every stage came from the copied caches
    stats = yaml.safe_load((out / "skills" / f"{QUICK_TASK}_mimo4" / "skill.yaml").read_text())["statistics"]
    assert stats and all(v["cached"] for v in stats.values())
    assert (out / "runs" / f"{QUICK_TASK}_mimo4_upright" / "report.json").is_file()
    # a second run in the same directory reuses the result whose key still matches
    # (a setting run alone, as the bench's --setting does, keys its result the same way)
    again = bench_grasp_framework(out, quick=True, seed=0, settings=("mimo4 upright",))
    again = again["settings"]["mimo4 upright"][QUICK_TASK]
    assert again["reused"] and (again["G"], again["R"]) == (res["G"], res["R"])
    kept = json.loads((out / "results" / f"{QUICK_TASK}_mimo4_upright.json").read_text())
    other = load_config(ExecuteConfig, None, [*TINY_EXECUTE, "seed=1"])
    assert _result_key(to_dict(other), out / "skills" / f"{QUICK_TASK}_mimo4", "src") != kept["key"]
    with pytest.raises(VilError, match="unknown grasp-framework setting.*known: 'mimo4 upright'"):
        bench_grasp_framework(out, quick=True, seed=0, settings=("mimo5 upright",))
    with pytest.raises(VilError, match="takes no option settings"):
        run_suite(get_suite("sim"), out, True, 0, settings=("mimo4 upright",))


# what check_place can say of a source carried to the goal and set down
PLACE_REASONS = {"success", "not_upright", "outside_container", "not_inside", "penetration", "not_at_rest"}


@pytest.mark.slow
def test_place_trials_set_the_source_down(tmp_path: Path) -> None:
    skill = tmp_path / "skill"
    learn([REPO_ROOT / "demos" / "place_mug"], load_config(LearnConfig, None, TINY_LEARN), skill)
    # trials one at a time until one gets the mug to the container (at most 4): which one does
    # depends on the machine's floating point (on earlier machines trial 0 or 1 did; on the one
    # of 2026-12-24 only trial 2)
    reasons: list[str] = []
    for first in range(4):
        cfg = load_config(ExecuteConfig, None, [*TINY_EXECUTE, f"first_trial={first}"])
        run_dir = tmp_path / f"run{first}"
        rep = run_execute(skill, cfg, run_dir, progress=False)
        reasons += [t.reason for t in rep.trials]
        carried = [t for t in rep.trials if t.grasp_success and t.reason not in ("dropped_in_transport", "unreachable")]
        if carried:
            break
    assert carried, reasons
    for t in carried:
        assert t.reason in PLACE_REASONS
        assert t.rearrange_success == (t.reason == "success")
        # the guarded descent ran, the hand let go and moved away, and the target was watched
        assert 0.0 <= t.metrics["lowered_m"] <= cfg.place.max_descent + cfg.place.press + 1e-6
        if t.metrics["touched_at_m"] is not None:  # it stopped within a step of the first contact
            assert t.metrics["lowered_m"] - t.metrics["touched_at_m"] <= cfg.place.press + cfg.place.descent_step + 1e-6
        assert t.metrics.get("retreat") != "unreachable"
        assert t.metrics["target_moved_m"] >= 0.0
        # the transport ended above the goal, the mug clear of the container's rim
        assert t.metrics["above_goal_m"] >= cfg.check_height - 1e-6
        assert {"tilt_deg", "penetration", "rest_motion"} <= set(t.metrics)
    ents = read_entity_paths(run_dir / "execute.rrd")
    assert "/execute/place" in ents


def test_unknown_robot_and_missing_skill(tmp_path: Path) -> None:
    with pytest.raises(VilError, match="does not exist"):
        run_execute(tmp_path / "no_skill", ExecuteConfig(), tmp_path / "run", progress=False)
    r = subprocess.run([sys.executable, "-m", "vil_app.cli", "execute", "--robot", "armar-x", "--skill",
                        str(tmp_path / "no_skill")], check=False, capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert "armar-de-sim" in r.stderr  # the known robots are listed


def test_trial_range_is_checked_before_anything_runs() -> None:
    with pytest.raises(VilError, match="first_trial must be >= 0"):
        load_config(ExecuteConfig, None, ["first_trial=-1"])
    with pytest.raises(VilError, match="trials must be > 0"):
        load_config(ExecuteConfig, None, ["trials=0"])
    with pytest.raises(VilError, match="grasp_attempts must be > 0"):
        load_config(ExecuteConfig, None, ["grasp_attempts=0"])
    with pytest.raises(VilError, match="band_m"):
        load_config(ExecuteConfig, None, ["left_behind.band_m=[0.04, 0.01]"])


def test_unknown_start_pose_is_refused_before_anything_is_written(tmp_path: Path) -> None:
    with pytest.raises(VilError, match="ready"):
        run_execute(tmp_path / "no_skill", ExecuteConfig(keyframe="nowhere"), tmp_path / "run", progress=False)
    assert not (tmp_path / "run").exists()
    with pytest.raises(VilError, match="threads must be at least 1"):
        run_execute(tmp_path / "no_skill", ExecuteConfig(threads=0), tmp_path / "run", progress=False)
    assert not (tmp_path / "run").exists()
    with pytest.raises(VilError, match="both 0"):
        run_execute(tmp_path / "no_skill", ExecuteConfig(grasp_samples=0, skill_grasps=0), tmp_path / "run",
                    progress=False)
    assert not (tmp_path / "run").exists()


@pytest.mark.slow
def test_a_missed_grasp_is_seen_and_tried_again(skill_dir: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from vil_app.sim.robot_sim import RobotSim

    closings = {"n": 0}
    set_hand = RobotSim.set_hand

    def first_closing_fails(self: RobotSim, side: str, fingers: float, thumb: float | None = None,
                            seconds: float = 0.5) -> None:
        # fault injection: the robot's first command to close the hand is lost (the hand stays open)
        if fingers >= 1.0 and closings["n"] == 0:
            closings["n"] += 1
            return set_hand(self, side, 0.0, 0.35, seconds)
        return set_hand(self, side, fingers, thumb, seconds)

    monkeypatch.setattr(RobotSim, "set_hand", first_closing_fails)
    cfg = load_config(ExecuteConfig, None, [*TINY_EXECUTE, "first_trial=2"])  # (trial 0 finds no plan; 2 lifts with its foot in view)
    t = run_execute(skill_dir, cfg, tmp_path / "run", progress=False).trials[0]
    assert closings["n"] == 1 and "lift_m" in t.metrics  # the tiny trial reaches its first lift
    assert t.metrics["first_attempt_grasp_success"] is False
    # the robot saw the source still there (rising first where its open hand hid the source's foot)
    assert t.metrics["left_behind_share_1"] >= cfg.left_behind.min_share
    assert t.metrics["grasp_attempts"] == 2 and t.metrics["attempt_1"].startswith("missed")
    assert "back_off" in t.timings
    assert t.reason  # the second attempt ran to an outcome of its own
    said = read_texts(tmp_path / "run" / "execute.rrd", "/execute/left_behind")
    assert said[0].endswith("still on the table: missed") and "backed off" in said[1]


def test_the_evaluator_is_left_out_for_a_category_it_ranks_poorly(skill_dir: Path) -> None:
    from vil_app.grasping.evaluator import load_evaluator
    from vil_app.pipeline.execute import Executor

    skill = Skill.load(skill_dir)
    auc = load_evaluator().meta["metrics"][f"holdout_auc_{skill.source_category}"]
    below = Executor(skill, load_config(ExecuteConfig, None, [f"evaluator_min_auc={auc + 0.01}"]))
    assert below.evaluator is None and f"{auc:.3f}" in below.evaluator_note
    at = Executor(skill, load_config(ExecuteConfig, None, [f"evaluator_min_auc={auc - 0.01}"]))
    assert at.evaluator is not None and at.evaluator_note == "on"
    assert Executor(skill, load_config(ExecuteConfig, None, ["use_evaluator=false"])).evaluator is None
    with pytest.raises(VilError, match="evaluator_min_auc"):
        load_config(ExecuteConfig, None, ["evaluator_min_auc=1.5"])


def test_a_pour_squeezes_harder_than_a_place_and_the_check_closes_as_the_hand(skill_dir: Path) -> None:
    from vil_app.pipeline.execute import Executor

    skill = Skill.load(skill_dir)
    assert skill.kind == "pour"
    pour = Executor(skill, load_config(ExecuteConfig, None, ["pour_squeeze=1.3"]))
    assert pour.cfg.grasp_check.trial.squeeze == 1.3 and pour.cfg.grasp_check.trial.on_table
    same = Executor(skill, load_config(ExecuteConfig, None, ["pour_squeeze=null", "grasp_check.trial.squeeze=1.1"]))
    assert same.cfg.grasp_check.trial.squeeze == 1.1
    with pytest.raises(VilError, match="pour_squeeze"):
        load_config(ExecuteConfig, None, ["pour_squeeze=-1"])


def test_a_set_down_that_could_not_finish_is_refused() -> None:
    for bad, name in (("place.descent_step=0", "descent_step"), ("place.press=-0.01", "press"),
                      ("place.max_descent=-0.03", "max_descent")):
        with pytest.raises(VilError, match=f"PlaceConfig.{name}"):
            load_config(ExecuteConfig, None, [bad])
    assert load_config(ExecuteConfig, None, ["place.press=0.0"]).place.press == 0.0
