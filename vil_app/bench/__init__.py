"""Benchmark suites (``vil-app bench NAME``). Each module here defines ``SUITE = BenchSuite(...)``;
suites print a rich table and write JSON. Only tests and bench read synthetic ground truth."""

from __future__ import annotations

import importlib
import json
import pkgutil
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from vil_app.errors import VilError
from vil_app.io import atomic_write_text


@dataclass(frozen=True)
class BenchSuite:
    """A named benchmark. ``run(out_dir, quick, seed, **options) -> dict`` returns the results
    (JSON-serialisable) and prints its own table; ``quick`` selects tiny settings for tests."""

    name: str
    help: str
    run: Callable[..., dict[str, Any]]


def suites() -> dict[str, BenchSuite]:
    found: dict[str, BenchSuite] = {}
    import vil_app.bench as pkg

    for mod in pkgutil.iter_modules(pkg.__path__):
        if mod.name.startswith("_"):
            continue
        module = importlib.import_module(f"vil_app.bench.{mod.name}")
        suite = getattr(module, "SUITE", None)
        if isinstance(suite, BenchSuite):
            found[suite.name] = suite
    return dict(sorted(found.items()))


def get_suite(name: str) -> BenchSuite:
    all_suites = suites()
    if name not in all_suites:
        raise VilError(f"unknown benchmark {name!r}; known: {', '.join(all_suites) or '(none)'}")
    return all_suites[name]


def run_suite(suite: BenchSuite, out_dir: Path, quick: bool, seed: int, **options: Any) -> dict[str, Any]:
    """Run ``suite``, refusing options it does not take (a typo must not run the whole default)."""
    import inspect

    params = inspect.signature(suite.run).parameters
    unknown = sorted(k for k in options if k not in params)
    if unknown:
        raise VilError(f"benchmark {suite.name!r} takes no option {', '.join(unknown)}")
    return suite.run(out_dir=out_dir, quick=quick, seed=seed, **options)


def write_results(out_dir: Path, name: str, results: dict[str, Any]) -> Path:
    path = Path(out_dir) / f"{name}.json"
    atomic_write_text(path, json.dumps(results, indent=2, default=float))
    return path


def print_table(title: str, columns: tuple[str, ...] | list[str], rows: list[tuple[str, ...]]) -> None:
    """A suite's result table on the console (rich)."""
    from rich.console import Console
    from rich.table import Table

    table = Table(title=title)
    for c in columns:
        table.add_column(c)
    for r in rows:
        table.add_row(*r)
    Console().print(table)
