"""``vil-app sim ...``: robot description generation and single simulated grasp trials."""

from __future__ import annotations

from pathlib import Path

import typer


def register(app: typer.Typer) -> None:
    sim = typer.Typer(help="Simulation: robot files, grasp trials.", no_args_is_help=True)
    app.add_typer(sim, name="sim")

    @sim.command("generate-robot")
    def generate_robot() -> None:
        """Regenerate robots/armar_de and robots/armar_de_hand from the dimensions in code."""
        from vil_app.robots.armar_de_description import generate

        for p in generate():
            typer.echo(str(p))

    @sim.command("grasp-trial")
    def grasp_trial(
        grasp: str = typer.Option("handle", help="Reference grasp on the canonical mug: handle or rim."),
        offset: str = typer.Option("0,0,0", help="Offset of the grasp in the hand frame, metres: x,y,z."),
        rotate: float = typer.Option(0.0, help="Rotation about the approach axis, degrees."),
        seed: int = typer.Option(0, help="Trial seed (shake directions)."),
        out: Path = typer.Option(Path("sim_out"), help="Output directory for the Rerun recording."),
    ) -> None:
        """Run one floating-hand grasp trial on the canonical mug and save sim.rrd."""
        import numpy as np

        from vil_app.errors import VilError
        from vil_app.objects import get_category
        from vil_app.sim.grasp_trial import run_grasp_trial
        from vil_app.sim.reference_grasps import (
            mug_handle_grasp,
            mug_rim_grasp,
            offset_grasp,
            rotated_about_approach,
        )
        from vil_app.sim.viz import log_grasp_trial
        from vil_app.viz.core import close_recording, open_recording

        makers = {"handle": mug_handle_grasp, "rim": mug_rim_grasp}
        if grasp not in makers:
            raise VilError(f"unknown grasp {grasp!r}; known: {', '.join(makers)}")
        try:
            off = np.array([float(v) for v in offset.split(",")])
            assert off.shape == (3,)
        except (ValueError, AssertionError):
            raise VilError(f"--offset must be three comma-separated numbers, got {offset!r}") from None
        mug = get_category("mug").canonical()
        T = rotated_about_approach(offset_grasp(makers[grasp](mug), off), rotate)
        res = run_grasp_trial(mug, T, seed=seed, record=True)
        out.mkdir(parents=True, exist_ok=True)
        rec = open_recording("vil-app-sim", out / "sim.rrd")
        log_grasp_trial(rec, "sim/grasp_trial", res, mug.mesh)
        close_recording(rec)
        typer.echo(f"{grasp}: {'success' if res.success else 'failure'} ({res.reason}); drift "
                   f"{res.drift_translation * 100:.1f} cm / {res.drift_rotation_deg:.1f} deg; "
                   f"{res.wall_time:.2f} s wall; recording {out / 'sim.rrd'}")
