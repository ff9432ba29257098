"""``vil-app train-evaluator``: sim-labelled grasp data (cached, resumable) -> the task-agnostic
grasp evaluation network on the frozen MIMO descriptors, with held-out AUC / accuracy."""

from __future__ import annotations

from pathlib import Path

import typer


def register(app: typer.Typer) -> None:
    @app.command("train-evaluator")
    def train_evaluator(
        instances: str = typer.Option("60", help="Train-split instances per category to run grasp trials on: "
                                                  "a count, optionally with exceptions, e.g. 120,bowl=20,container=20."),
        categories: str = typer.Option("mug,bottle,bowl,container", help="Comma-separated categories."),
        generate: bool = typer.Option(True, help="Run the missing grasp trials first (cached, resumable)."),
        variant: str = typer.Option("mimo4", help="MIMO variant whose frozen descriptors the evaluator uses."),
        epochs: int = typer.Option(40, help="Training epochs."),
        geometry: bool = typer.Option(True, help="Add the keypoints' nearest-surface offsets and the centroid "
                                                 "(hand frame) to the MIMO descriptors (--no-geometry: descriptors only)."),
        workers: int = typer.Option(1, help="Grasp-trial worker processes."),
        seed: int = typer.Option(0, help="Seed for data generation and training."),
        out: Path = typer.Option(None, help="Output directory (default: the user cache, evaluator/runs)."),
        ship: bool = typer.Option(False, help="Write the weights and model card into vil_app/weights/evaluator/."),
    ) -> None:
        """Train the grasp evaluation network (held-out AUC and accuracy are printed)."""
        import time

        from rich.console import Console
        from rich.table import Table

        from vil_app.grasping.evaluator import EVALUATOR_WEIGHTS, EvaluatorNetConfig, EvaluatorTrainConfig, model_card
        from vil_app.grasping.evaluator import train_evaluator as run_training
        from vil_app.grasping.evaluator_data import EvaluatorDataConfig, parse_instances
        from vil_app.grasping.hand_model import load_hand
        from vil_app.io import atomic_write_text
        from vil_app.mimo.field import load_mimo
        from vil_app.paths import cache_dir

        console = Console()
        t0 = time.perf_counter()
        cats = tuple(c.strip() for c in categories.split(",") if c.strip())
        n_default, n_by_category = parse_instances(instances)
        dcfg = EvaluatorDataConfig(categories=cats, instances_per_category=n_default,
                                   instances_by_category=n_by_category, seed=seed)
        tcfg = EvaluatorTrainConfig(net=EvaluatorNetConfig(geometry=geometry), epochs=epochs, seed=seed)
        fields = {c: load_mimo(c, variant) for c in cats}  # fail early if weights are missing
        result = run_training(dcfg, tcfg, fields, load_hand().keypoints, generate=generate, workers=workers, log=True)
        seconds = time.perf_counter() - t0
        n_by_cat = result.evaluator.meta["n_by_category"]

        table = Table(title="grasp evaluator (held-out instances)")
        table.add_column("metric")
        table.add_column("value", justify="right")
        for k, v in result.metrics.items():
            table.add_row(k, f"{v:.4f}" if isinstance(v, float) else str(v))
        for c, n in result.evaluator.meta["holdout_by_category"].items():
            table.add_row(f"held-out grasps {c}", str(n))
        console.print(table)

        target = EVALUATOR_WEIGHTS.parent if ship else (out or cache_dir("evaluator") / "runs")
        target.mkdir(parents=True, exist_ok=True)
        result.evaluator.save(target / EVALUATOR_WEIGHTS.name)
        command = (f"vil-app train-evaluator --instances {instances} --categories {','.join(cats)} --variant {variant} "
                   f"--epochs {epochs} --seed {seed}" + ("" if geometry else " --no-geometry") + " --ship")
        atomic_write_text(target / "model_card.md", model_card(result.metrics, tcfg, dcfg, n_by_cat, variant, seconds,
                                                               command))
        console.print(f"weights and model card written to {target}")
