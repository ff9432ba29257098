"""Stage orchestration: each stage's result is cached in the run's output directory and reloaded
on the next run unless its inputs or config changed (or ``force``)."""

from __future__ import annotations

import hashlib
import json
import shutil
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Generic, TypeVar

from vil_app.config import to_dict
from vil_app.errors import VilError
from vil_app.io import atomic_dir, atomic_write_text

R = TypeVar("R")


def fingerprint(*parts: Any) -> str:
    """A stable hash of configs (dataclasses), strings, numbers, paths and upstream fingerprints.

    Files are hashed by content, directories by the content of every file below them.
    """
    h = hashlib.sha256()
    for p in parts:
        if isinstance(p, Path):
            if p.is_dir():
                for f in sorted(x for x in p.rglob("*") if x.is_file()):
                    h.update(str(f.relative_to(p)).encode())
                    h.update(hashlib.sha256(f.read_bytes()).digest())
            elif p.is_file():
                h.update(hashlib.sha256(p.read_bytes()).digest())
            else:
                h.update(f"missing:{p}".encode())
        else:
            try:
                data = to_dict(p)
            except Exception:  # noqa: BLE001 - anything not a config is hashed by its repr
                data = repr(p)
            h.update(json.dumps(data, sort_keys=True, default=repr).encode())
    return h.hexdigest()[:16]


@dataclass
class StageRecord:
    """What one stage did in this run, for the final summary."""

    name: str
    cached: bool
    seconds: float
    summary: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class Stage(Generic[R]):
    """A named stage: ``compute() -> R``; ``save(R, dir)``; ``load(dir) -> R``;
    ``summarize(R) -> dict`` for the terminal table."""

    name: str
    compute: Callable[[], R]
    save: Callable[[R, Path], None]
    load: Callable[[Path], R]
    summarize: Callable[[R], dict[str, Any]] = lambda r: {}


def run_stage(stage: Stage[R], out_dir: Path, key: str, force: bool, records: list[StageRecord]) -> R:
    """Reload ``out_dir/<name>`` if its fingerprint equals ``key``; else compute and save it
    atomically. A failing stage leaves earlier stages' caches untouched."""
    d = Path(out_dir) / stage.name
    fp = d / "fingerprint.txt"
    t0 = time.perf_counter()
    if not force and fp.is_file() and fp.read_text().strip() == key:
        try:
            result = stage.load(d)
        except Exception as e:  # noqa: BLE001 - a corrupt cache is recomputed, and said so
            records.append(StageRecord(stage.name, False, 0.0, {"note": f"cache unreadable ({e}); recomputed"}))
        else:
            records.append(StageRecord(stage.name, True, time.perf_counter() - t0, stage.summarize(result)))
            return result
    try:
        result = stage.compute()
    except VilError as e:
        if e.stage is None:
            e.stage = stage.name
        raise
    with atomic_dir(d) as tmp:
        stage.save(result, tmp)
        atomic_write_text(tmp / "fingerprint.txt", key)
    records.append(StageRecord(stage.name, False, time.perf_counter() - t0, stage.summarize(result)))
    return result


def clear_stage(out_dir: Path, name: str) -> None:
    d = Path(out_dir) / name
    if d.exists():
        shutil.rmtree(d)
