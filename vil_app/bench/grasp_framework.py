"""``vil-app bench grasp-framework``: the paper's T7-T10 table (grasp G and rearrangement R
success on unseen ``test`` instances, one demo, one view), with ablations side by side:
MIMO4 upright and arbitrary, MIMO4 without evaluation/refinement, and the ``ndf`` variant
(occupancy only) where its weights exist. Skills are learned from the bundled demos."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import numpy as np

from vil_app.bench import BenchSuite
from vil_app.errors import VilError
from vil_app.paths import REPO_ROOT

TASKS = ("place_mug", "pour_mug", "place_bottle", "pour_bottle")
PAPER = {  # Table "tab:isaac" of the paper: (G, R) per task, T7-T10
    "MIMO4 (paper)": {"place_mug": (0.94, 0.88), "pour_mug": (0.96, 0.94), "place_bottle": (0.90, 0.80),
                      "pour_bottle": (0.98, 0.88), "mean": (0.95, 0.88)},
    "NIFT (paper)": {"place_mug": (0.80, 0.62), "pour_mug": (0.92, 0.80), "place_bottle": (0.86, 0.08),
                     "pour_bottle": (0.92, 0.68), "mean": (0.88, 0.55)},
}
SETTINGS = (  # name, MIMO variant, pose, evaluator
    ("mimo4 upright", "mimo4", "upright", True),
    ("mimo4 arbitrary", "mimo4", "arbitrary", True),
    ("mimo4 no-eval upright", "mimo4", "upright", False),
    ("ndf upright", "ndf", "upright", False),
)


def _skill(task: str, variant: str, root: Path, seed: int) -> Path:
    from vil_app.pipeline.learn import LearnConfig, learn

    out = root / f"{task}_{variant}"
    learn([REPO_ROOT / "demos" / task], LearnConfig(seed=seed, mimo_variant=variant), out_dir=out)
    return out


def run(out_dir: Path, quick: bool, seed: int, trials: int = 50) -> dict[str, Any]:
    from rich.console import Console
    from rich.table import Table

    from vil_app.pipeline.execute import ExecuteConfig, run_execute

    out_dir = Path(out_dir)
    tasks = TASKS[:1] if quick else TASKS
    settings = SETTINGS[:1] if quick else SETTINGS
    n = 1 if quick else trials
    results: dict[str, Any] = {"trials_per_task": n, "seed": seed, "settings": {}, "paper": PAPER}
    for name, variant, pose, use_eval in settings:
        per_task: dict[str, Any] = {}
        for task in tasks:
            t0 = time.perf_counter()
            try:
                skill_dir = _skill(task, variant, out_dir / "skills", seed)
                cfg = ExecuteConfig(trials=n, seed=seed, pose=pose, split="test", use_evaluator=use_eval)
                rep = run_execute(skill_dir, cfg, out_dir / "runs" / f"{task}_{name.replace(' ', '_')}", progress=False)
            except VilError as e:
                per_task[task] = {"error": str(e)}
                continue
            times = [sum(t.timings.values()) for t in rep.trials]
            per_task[task] = {
                "G": rep.grasp_rate, "R": rep.rearrange_rate, "failure_reasons": rep.failure_reasons(),
                "seconds_per_trial": float(np.mean(times)) if times else None,
                "stage_seconds": {k: float(np.mean([t.timings.get(k, 0.0) for t in rep.trials]))
                                  for k in (rep.trials[0].timings if rep.trials else {})},
                "wall_seconds": time.perf_counter() - t0,
            }
        # a task whose skill could not be learned (or run) counts as 0 / 0 in the mean
        vals = list(per_task.values())
        per_task["mean"] = {"G": float(np.mean([v.get("G", 0.0) for v in vals])) if vals else None,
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
        for task, v in row.items():
            if isinstance(v, dict) and v.get("failure_reasons"):
                console.print(f"{name} / {task}: failures {v['failure_reasons']}")
            if isinstance(v, dict) and "error" in v:
                console.print(f"{name} / {task}: not run (0 / 0 in the mean): {v['error']}")
    return results


SUITE = BenchSuite("grasp-framework", "T7-T10 grasp and rearrangement success with the paper's numbers", run)
