"""``vil-app train-mimo`` and ``vil-app mimo calibrate|show|reconstruct``."""

from __future__ import annotations

from pathlib import Path

import typer

mimo_app = typer.Typer(help="Inspect the MIMO neural fields (reconstruction, descriptors, transfer).",
                       no_args_is_help=True)


def register(app: typer.Typer) -> None:
    @app.command("train-mimo")
    def train_mimo(
        category: str = typer.Option(..., help="Object category (mug, bowl, bottle, container)."),
        variant: str = typer.Option("mimo4", help="ndf | mimo3 | mimo4"),
        config: Path = typer.Option(None, help="YAML preset (e.g. configs/mimo/mug.yaml)."),
        out: Path = typer.Option(None, help="Run directory (default: the user cache)."),
        resume: bool = typer.Option(False, help="Continue the checkpoint in --out."),
        ship: bool = typer.Option(False, help="Export fp16 weights + model card to vil_app/weights/mimo/."),
        device: str = typer.Option("cpu", help="cpu or cuda."),
        set_: list[str] = typer.Option([], "--set", help="Config override key.sub=value (repeatable)."),
    ) -> None:
        """Train a MIMO model (builds its dataset first). Under ``torchrun`` it runs DDP."""
        from vil_app.mimo.train import (
            _dist_info,
            default_run_dir,
            export_weights,
            resolve_config,
            torn_down_process_group,
            train,
        )

        cfg = resolve_config(category, variant, config, tuple(set_))
        run_dir = out or default_run_dir(category, variant)
        with torn_down_process_group():
            metrics = train(cfg, run_dir, resume=resume, device=device)
            if _dist_info()[0] == 0:
                typer.echo(" ".join(f"{k}={v:.4g}" for k, v in metrics.items() if isinstance(v, float)))
                if ship:
                    cmd = (f"vil-app train-mimo --category {category} --variant {variant}"
                           + (f" --config {config}" if config else "") + " --ship")
                    shipped = export_weights(run_dir, command=cmd)
                    from vil_app.mimo.calibrate import calibrate_weights

                    cal = calibrate_weights(shipped, write=True)
                    typer.echo(f"shipped {shipped} (occupancy threshold {cal.threshold:.2f})")

    @mimo_app.command("calibrate")
    def calibrate(
        category: str = typer.Option(..., help="Object category of a shipped model."),
        variant: str = typer.Option("mimo4", help="ndf | mimo3 | mimo4"),
        views: int = typer.Option(3, help="Partial views per validation instance."),
        write: bool = typer.Option(False, help="Store the threshold in the shipped weights and model card."),
    ) -> None:
        """Choose the occupancy threshold of reconstructions on the model's validation instances."""
        from rich.console import Console
        from rich.table import Table

        from vil_app.errors import VilError
        from vil_app.mimo.calibrate import CalibrationConfig, calibrate_weights
        from vil_app.mimo.field import weights_path

        path = weights_path(category, variant)
        if not path.is_file():
            raise VilError(f"no shipped MIMO weights {path.name}")
        cal = calibrate_weights(path, CalibrationConfig(views=views), write=write)
        table = Table(title=f"{category}/{variant}: IoU of occupancy >= t, {views} partial views of each of "
                            f"{len(cal.instances)} validation instances")
        table.add_column("threshold")
        table.add_column("IoU")
        for t, v in cal.iou.items():
            table.add_row(f"{t:.2f}" + (" (chosen)" if t == cal.threshold else ""), f"{v:.3f}")
        Console().print(table)
        if write:
            typer.echo(f"wrote occupancy threshold {cal.threshold:.2f} into {path}")

    @mimo_app.command("show")
    def show(
        category: str = typer.Option("mug", help="Object category."),
        variant: str = typer.Option("mimo4", help="ndf | mimo3 | mimo4"),
        out: Path = typer.Option(Path("mimo_show"), help="Output directory for the .rrd recording."),
        seed: int = typer.Option(0, help="Seed for the pose, view and transfer."),
    ) -> None:
        """Log a partial view, its reconstruction, descriptor colours and a transferred pose to Rerun."""
        from vil_app.mimo.show import show_mimo

        path = show_mimo(category, variant, out, seed)
        typer.echo(f"recording written to {path}")

    @mimo_app.command("reconstruct")
    def reconstruct(
        points: Path = typer.Argument(..., help="Point cloud: .npy (N, 3) or .ply, metres."),
        category: str = typer.Option(..., help="Object category of the cloud."),
        variant: str = typer.Option("mimo4"),
        out: Path = typer.Option(Path("reconstruction.ply"), help="Output mesh (.ply/.obj/.stl)."),
        threshold: float = typer.Option(None, help="Occupancy level of the surface (default: the model's "
                                                   "calibrated one; learn and execute use 0.5)."),
    ) -> None:
        """Reconstruct a watertight mesh from a (partial) point cloud."""
        import numpy as np

        from vil_app.errors import VilError
        from vil_app.io import atomic_path
        from vil_app.mimo import load_mimo

        if not points.exists():
            raise VilError(f"point cloud {points} does not exist")
        if points.suffix == ".npy":
            pts = np.load(points)
        else:
            import trimesh

            pts = np.asarray(trimesh.load(points).vertices)
        from vil_app.mimo.field import MiseConfig

        if threshold is not None and not 0.0 < threshold < 1.0:
            raise VilError(f"--threshold must be an occupancy probability in (0, 1), got {threshold}")
        field = load_mimo(category, variant)
        mesh = field.reconstruct(pts, MiseConfig(threshold=threshold))
        typer.echo(f"occupancy threshold {field.threshold if threshold is None else threshold:.2f}")
        with atomic_path(out) as tmp:
            mesh.export(tmp, file_type=out.suffix.lstrip("."))
        typer.echo(f"{out}: {len(mesh.vertices)} vertices, watertight={mesh.is_watertight}")

    app.add_typer(mimo_app, name="mimo")
