"""``vil-app perceive DEMO_DIR``: run the perception stage alone, print a summary, write the
Demonstration and a Rerun recording (all or nothing)."""

from __future__ import annotations

from pathlib import Path

import typer


def register(app: typer.Typer) -> None:
    @app.command("perceive")
    def perceive_cmd(
        demo_dir: Path = typer.Argument(..., help="Demo directory (task.yaml, camera.yaml, rgb/, depth/)."),
        out: Path = typer.Option(None, help="Output directory (default: out/perceive/<demo name>)."),
        config: Path = typer.Option(None, help="YAML file overriding PerceptionConfig defaults."),
        set_: list[str] = typer.Option([], "--set", help="Config override key.sub=value (repeatable)."),
        rrd: bool = typer.Option(True, help="Write perceive.rrd (Rerun recording)."),
    ) -> None:
        """Perceive a demonstration video: hand poses, grasp, object clouds, movement primitive."""
        from rich.console import Console
        from rich.table import Table

        from vil_app.config import load_config, save_config
        from vil_app.demo.format import load_demo
        from vil_app.io import atomic_dir
        from vil_app.perception.config import PerceptionConfig
        from vil_app.perception.stage import perceive

        cfg = load_config(PerceptionConfig, config, set_)
        demo = load_demo(demo_dir)
        out_dir = out if out is not None else Path("out") / "perceive" / Path(demo_dir).resolve().name
        with atomic_dir(out_dir) as tmp:
            rec = None
            if rrd:
                from vil_app.viz.blueprint import send_blueprint
                from vil_app.viz.core import close_recording, open_recording

                rec = open_recording("vil-app perceive", tmp / "perceive.rrd")
                send_blueprint(rec, "demo")
            try:
                dem = perceive(demo, cfg, rec)
            finally:
                if rec is not None:
                    close_recording(rec)
            dem.save(tmp / "demonstration")
            save_config(cfg, tmp / "config.yaml")
        table = Table(title=f"perceived {demo_dir}")
        table.add_column("what")
        table.add_column("value")
        for k, v in dem.summary().items():
            table.add_row(k, str(v))
        table.add_row("runtime (s)", f"{dem.timings.get('total_s', 0.0):.1f}")
        Console().print(table)
        typer.echo(f"demonstration written to {out_dir / 'demonstration'}")
        if rrd:
            typer.echo(f"recording: {out_dir / 'perceive.rrd'} (open with `vil-app view {out_dir / 'perceive.rrd'}`)")
