"""``vil-app execute``: run a learned skill on the simulated robot."""

from __future__ import annotations

from pathlib import Path

import typer


def register(app: typer.Typer) -> None:
    @app.command("execute")
    def execute(
        robot: str = typer.Option("armar-de-sim", help="Robot to execute with (registry name)."),
        skill: Path = typer.Option(Path("skills/pour_mug"), help="Skill directory written by `vil-app learn`."),
        trials: int = typer.Option(3, min=1, help="Number of trials, each with fresh objects."),
        first_trial: int = typer.Option(0, min=0, help="Index of the first trial (trial i is the same in any run of the seed)."),
        seed: int = typer.Option(0, help="Seed: the same seed gives the same trials and outcomes."),
        pose: str = typer.Option("upright", help="upright (random yaw) or arbitrary (random orientation, settled by physics)."),
        split: str = typer.Option("test", help="Object split for novel instances: test or ood."),
        scene: str = typer.Option("random", help="random placements, or demo (the demonstration's objects)."),
        objects: list[Path] = typer.Option([], "--objects", help="Your own meshes: source then target (repeat the option)."),
        out: Path = typer.Option(None, help="Output directory (default runs/execute_<task>)."),
        config: Path = typer.Option(None, help="YAML file overriding ExecuteConfig."),
        set_: list[str] = typer.Option([], "--set", help="Override a config value, e.g. --set grasp_samples=32."),
        no_evaluator: bool = typer.Option(False, "--no-evaluator", help="Skip grasp evaluation and refinement (ablation)."),
    ) -> None:
        """Perform a learned skill with the simulated robot on objects it has never seen."""
        from rich.console import Console
        from rich.table import Table

        from vil_app.config import load_config
        from vil_app.pipeline.execute import ExecuteConfig, run_execute

        overrides = [f"robot={robot}", f"trials={trials}", f"first_trial={first_trial}", f"seed={seed}", f"pose={pose}", f"split={split}",
                     f"scene={scene}", *(["use_evaluator=false"] if no_evaluator else []), *set_]
        cfg = load_config(ExecuteConfig, config, overrides)
        out_dir = out or Path("runs") / f"execute_{skill.name}"
        report = run_execute(skill, cfg, out_dir, tuple(objects))
        console = Console()
        t = Table(title=f"{report.task}: {len(report.trials)} trial(s) on {cfg.split} objects, {cfg.pose}")
        for col in ("trial", "source", "target", "grasp", "task", "reason", "time (s)"):
            t.add_column(col)
        for r in report.trials:
            t.add_row(str(r.index), r.source, r.target, "ok" if r.grasp_success else "fail",
                      "ok" if r.rearrange_success else "fail", r.reason, f"{sum(r.timings.values()):.1f}")
        console.print(t)
        console.print(f"grasp success {report.grasp_rate:.2f} (first attempts {report.first_attempt_grasp_rate:.2f}), "
                      f"rearrangement success {report.rearrange_rate:.2f}; "
                      f"failure reasons: {report.failure_reasons() or 'none'}")
        console.print(f"report: {out_dir / 'report.json'}")
        console.print(f"recording: vil-app view {out_dir / 'execute.rrd'}  (add --web on a machine without a display)")
