"""``vil-app learn DEMO_DIR [DEMO_DIR...]``: learn a task-oriented grasping skill."""

from __future__ import annotations

from pathlib import Path

import typer


def register(app: typer.Typer) -> None:
    @app.command("learn")
    def learn_cmd(
        demo_dirs: list[Path] = typer.Argument(..., help="One or more demo directories of the same task (few-shot)."),
        out: Path | None = typer.Option(None, "--out", help="Skill directory (default skills/<task>/)."),
        config: Path | None = typer.Option(None, "--config", help="YAML preset (default configs/learn.yaml)."),
        set_: list[str] = typer.Option([], "--set", help="Override a config key: key.sub=value (repeatable)."),
        force: bool = typer.Option(False, "--force", help="Recompute every stage (ignore the caches)."),
        workers: int | None = typer.Option(None, "--workers", help="Processes for the simulated trials (default 2)."),
        seed: int | None = typer.Option(None, "--seed", help="Seed for everything random (default 0)."),
    ) -> None:
        """Learn a skill from human RGB-D demonstrations: perception, MIMO reconstruction,
        reference descriptors, grasp candidates, discrimination + transfer, simulated trials,
        Riemannian GMM. Stages are cached in the skill directory."""
        import time

        from rich.console import Console
        from rich.table import Table

        from vil_app.config import load_config
        from vil_app.pipeline.learn import learn
        from vil_app.pipeline.learn_config import LearnConfig, default_config_path

        console = Console()
        overrides = list(set_)
        if workers is not None:
            overrides.append(f"workers={workers}")
        if seed is not None:
            overrides.append(f"seed={seed}")
        cfg_path = config if config is not None else (default_config_path() if default_config_path().is_file() else None)
        cfg = load_config(LearnConfig, cfg_path, overrides)
        t0 = time.perf_counter()
        with console.status("learning ...") as status:
            res = learn(demo_dirs, cfg, out, force=force, progress=lambda s: status.update(f"[bold]{s}[/bold]"))
        table = Table(title=f"vil-app learn: {res.skill.task} ({res.skill.kind}, {res.skill.source_category} -> "
                            f"{res.skill.target_category}, {len(demo_dirs)} demo{'s' if len(demo_dirs) > 1 else ''})")
        table.add_column("stage")
        table.add_column("cached")
        table.add_column("time (s)", justify="right")
        table.add_column("counts")
        for r in res.records:
            table.add_row(r.name, "yes" if r.cached else "no", f"{r.seconds:.1f}",
                          ", ".join(f"{k.strip()}: {v}" for k, v in r.summary.items()))
        console.print(table)
        g = res.skill.gmm
        console.print(f"GMM: {g.n_components} component(s) over {g.n_samples} successful, task-relevant grasps")
        console.print(f"total {time.perf_counter() - t0:.1f} s")
        console.print(f"skill written to [bold]{res.skill_dir}[/bold]")
        console.print(f"open the recording: [bold]vil-app view {res.rrd_path}[/bold]")
