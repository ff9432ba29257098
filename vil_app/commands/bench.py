"""``vil-app bench SUITE``: run a benchmark suite, print its table, write JSON."""

from __future__ import annotations

from pathlib import Path

import typer


def register(app: typer.Typer) -> None:
    @app.command("bench")
    def bench(
        suite: str = typer.Argument(..., help="Benchmark suite (run `vil-app bench list`)."),
        out: Path = typer.Option(Path("bench_results"), help="Directory for the JSON results."),
        quick: bool = typer.Option(False, help="Tiny settings (a smoke run, as in the tests)."),
        seed: int = typer.Option(0, help="Seed for everything random in the benchmark."),
        trials: int = typer.Option(0, help="Trials per case where the suite has trials (0 = suite default)."),
        setting: list[str] = typer.Option([], help="Run only these settings of a suite that has several "
                                          "(repeatable; grasp-framework: e.g. 'mimo4 upright')."),
    ) -> None:
        """Run a benchmark suite (render, mimo, perception, sim, learn, grasp-framework, ...)."""
        from vil_app.bench import get_suite, run_suite, suites, write_results

        if suite == "list":
            for s in suites().values():
                typer.echo(f"{s.name:18s} {s.help}")
            return
        s = get_suite(suite)
        options: dict[str, object] = {"trials": trials} if trials else {}
        if setting:
            options["settings"] = tuple(setting)
        results = run_suite(s, out, quick, seed, **options)
        path = write_results(out, s.name, results)
        typer.echo(f"results written to {path}")
