"""``vil-app bench grasp-framework``: the paper's T7-T10 table (grasp G and rearrangement R
success on unseen ``test`` instances, one demo, one view), with ablations side by side:
MIMO4 upright and arbitrary, MIMO4 without evaluation/refinement, and the ``ndf`` variant
(occupancy only) where its weights exist. Skills are learned from the bundled demos.

A full run takes hours on a 2-core CPU, so it resumes: learning reuses its stage caches under
``<out>/skills/`` and each (task, setting) result is kept in ``<out>/results/`` under a key of
the execute config, the skill's stage fingerprints and the package source; a rerun in the same
``--out`` reuses the results whose key still matches and runs the rest."""

from __future__ import annotations

import dataclasses
import hashlib
import json
import time
from pathlib import Path
from typing import Any

import numpy as np

from vil_app.bench import BenchSuite
from vil_app.errors import VilError
from vil_app.io import atomic_write_text
from vil_app.paths import PACKAGE_ROOT, REPO_ROOT, robots_dir

TASKS = ("place_mug", "pour_mug", "place_bottle", "pour_bottle")
PAPER = {  # Table "tab:isaac" of the paper: (G, R) per task, T7-T10
    "MIMO4 (paper)": {"place_mug": (0.94, 0.88), "pour_mug": (0.96, 0.94), "place_bottle": (0.90, 0.80),
                      "pour_bottle": (0.98, 0.88), "mean": (0.95, 0.88)},
    "NIFT (paper)": {"place_mug": (0.80, 0.62), "pour_mug": (0.92, 0.80), "place_bottle": (0.86, 0.08),
                     "pour_bottle": (0.92, 0.68), "mean": (0.88, 0.55)},
}
SETTINGS: tuple[tuple[str, str, str, dict[str, Any]], ...] = (  # name, MIMO variant, pose, ExecuteConfig changes
    ("mimo4 upright", "mimo4", "upright", {}),
    ("mimo4 arbitrary", "mimo4", "arbitrary", {}),
    # the defaults leave the evaluator out where it ranks a category poorly (evaluator_min_auc): here it is on for all
    ("mimo4 eval-all upright", "mimo4", "upright", {"evaluator_min_auc": 0.0}),
    ("mimo4 no-eval upright", "mimo4", "upright", {"use_evaluator": False}),
    ("ndf upright", "ndf", "upright", {"use_evaluator": False}),
)


# Tiny settings of ``--quick`` (and of the execute tests, which share the learned skill)
QUICK_LEARN = (
    "candidates.n_candidates=40", "discriminate.top_k=12", "discriminate.n_starts=4", "discriminate.iters=20",
    "discriminate.n_perturb=2", "placement.n_starts=2", "placement.iters=10", "placement.n_queries=64",
    "sim.record_trials=1", "sim.relevance=grasp", "reconstruction.n_points=500", "gmm.k_max=2",
    "gmm.n_init=2", "gmm.robust_copies=2",
)
QUICK_EXECUTE = ("trials=1", "grasp_samples=4", "skill_grasps=2", "use_evaluator=false", "object_transfer_iters=10",
                 "object_transfer_starts=2", "grasp_transfer_iters=5", "completion_points=500")
QUICK_TASK = "pour_mug"  # the README's demo


def _skill(task: str, variant: str, root: Path, seed: int, quick: bool) -> Path:
    """Learn (or reload from the stage caches) the skill of the bundled demo of ``task``."""
    from vil_app.config import load_config
    from vil_app.pipeline.learn import LearnConfig, learn

    out = root / f"{task}_{variant}"
    cfg = load_config(LearnConfig, None, [*(QUICK_LEARN if quick else ()), f"seed={seed}", f"mimo_variant={variant}"])
    learn([REPO_ROOT / "demos" / task], cfg, out_dir=out)
    return out


def _source_digest() -> str:
    """The package's code, shipped weights and robot files, which every trial depends on."""
    h = hashlib.sha256()
    for root in (PACKAGE_ROOT, robots_dir()):
        for f in sorted(p for p in root.rglob("*") if p.is_file() and "__pycache__" not in p.parts):
            h.update(f.relative_to(root).as_posix().encode())
            h.update(f.read_bytes())
    return h.hexdigest()


def _result_key(cfg_dict: dict[str, Any], skill_dir: Path, source: str) -> str:
    """What a (task, setting) result depends on: the execute config, the learned skill (its stage
    fingerprints, which cover demos, learn config and MIMO weights) and the package source."""
    h = hashlib.sha256(json.dumps(cfg_dict, sort_keys=True, default=str).encode())
    for fp in sorted((skill_dir / "stages").glob("*/fingerprint.txt")):
        h.update(fp.parent.name.encode())
        h.update(fp.read_bytes())
    h.update(source.encode())
    return h.hexdigest()


def _chosen(names: tuple[str, ...] | None, quick: bool) -> tuple[tuple[str, str, str, dict[str, Any]], ...]:
    """The settings to run: all of them, the first under ``quick``, or those named."""
    if names is None:
        return SETTINGS[:1] if quick else SETTINGS
    known = {s[0]: s for s in SETTINGS}
    bad = [n for n in names if n not in known]
    if bad:
        raise VilError(f"unknown grasp-framework setting(s) {', '.join(map(repr, bad))}; known: "
                       + ", ".join(repr(k) for k in known))
    return tuple(known[n] for n in names)


def run(out_dir: Path, quick: bool, seed: int, trials: int = 50,
        settings: tuple[str, ...] | None = None) -> dict[str, Any]:
    """Run the chosen settings; each (task, setting) result is reused while its key matches, so
    settings run in separate processes (same ``out_dir``) and a last run without ``settings``
    prints the whole table from what they kept."""
    from rich.console import Console
    from rich.table import Table

    from vil_app.config import load_config, to_dict
    from vil_app.pipeline.execute import ExecuteConfig, run_execute

    out_dir = Path(out_dir)
    tasks = (QUICK_TASK,) if quick else TASKS
    chosen = _chosen(settings, quick)
    n = 1 if quick else trials
    base = load_config(ExecuteConfig, None, list(QUICK_EXECUTE) if quick else [])
    source = _source_digest()
    results: dict[str, Any] = {"trials_per_task": n, "seed": seed, "settings": {}, "paper": PAPER}
    for name, variant, pose, changes in chosen:
        per_task: dict[str, Any] = {}
        for task in tasks:
            t0 = time.perf_counter()
            slug = f"{task}_{name.replace(' ', '_')}"
            try:
                skill_dir = _skill(task, variant, out_dir / "skills", seed, quick)
                cfg = dataclasses.replace(base, trials=n, seed=seed, pose=pose, split="test", **changes)
                key = _result_key(to_dict(cfg), skill_dir, source)
                kept = out_dir / "results" / f"{slug}.json"
                if kept.is_file() and (old := json.loads(kept.read_text())).get("key") == key:
                    per_task[task] = {**old["result"], "reused": True}
                    continue
                rep = run_execute(skill_dir, cfg, out_dir / "runs" / slug, progress=False)
            except VilError as e:
                per_task[task] = {"error": str(e)}
                continue
            times = [sum(t.timings.values()) for t in rep.trials]
            per_task[task] = {
                "G": rep.grasp_rate, "G_first_attempt": rep.first_attempt_grasp_rate, "R": rep.rearrange_rate,
                "failure_reasons": rep.failure_reasons(),
                "seconds_per_trial": float(np.mean(times)) if times else None,
                "stage_seconds": {k: float(np.mean([t.timings.get(k, 0.0) for t in rep.trials]))
                                  for k in (rep.trials[0].timings if rep.trials else {})},
                "wall_seconds": time.perf_counter() - t0,
            }
            atomic_write_text(kept, json.dumps({"key": key, "result": per_task[task]}, indent=2))
            per_task[task] = {**per_task[task], "reused": False}
        # a task whose skill could not be learned (or run) counts as 0 / 0 in the mean
        vals = list(per_task.values())
        per_task["mean"] = {"G": float(np.mean([v.get("G", 0.0) for v in vals])) if vals else None,
                            "G_first_attempt": float(np.mean([v.get("G_first_attempt", v.get("G", 0.0)) for v in vals]))
                            if vals else None,
                            "R": float(np.mean([v.get("R", 0.0) for v in vals])) if vals else None}
        results["settings"][name] = per_task

    table = Table(title=f"Grasp framework T7-T10: {n} trial(s) per task, test split, single demo, single view")
    table.add_column("setting")
    for task in (*tasks, "mean"):
        table.add_column(f"{task} G/R")
    for name, row in [*results["settings"].items(), *PAPER.items()]:
        cells = []
        for task in (*tasks, "mean"):
            v = row.get(task)
            if isinstance(v, tuple):
                cells.append(f"{v[0]:.2f} / {v[1]:.2f}")
            elif isinstance(v, dict) and v.get("G") is not None:
                cells.append(f"{v['G']:.2f} / {v['R']:.2f}")
            elif isinstance(v, dict) and "error" in v:
                cells.append("n/a")
            else:
                cells.append("-")
        table.add_row(name, *cells)
    console = Console()
    console.print(table)
    for name, row in results["settings"].items():
        if row.get("mean", {}).get("G_first_attempt") is not None:
            console.print(f"{name}: grasp success of first attempts (the paper's protocol) "
                          f"{row['mean']['G_first_attempt']:.2f}, with a second attempt {row['mean']['G']:.2f}")
        for task, v in row.items():
            if isinstance(v, dict) and v.get("failure_reasons"):
                console.print(f"{name} / {task}: failures {v['failure_reasons']}")
            if isinstance(v, dict) and "error" in v:
                console.print(f"{name} / {task}: not run (0 / 0 in the mean): {v['error']}")
            if isinstance(v, dict) and v.get("reused"):
                console.print(f"{name} / {task}: reused from {out_dir / 'results'} (same config, skill and code)")
    return results


SUITE = BenchSuite("grasp-framework", "T7-T10 grasp and rearrangement success with the paper's numbers", run)
