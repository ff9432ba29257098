"""Small synthetic demos shared by the demo tests (160x144, sped up, generated once per session)."""

from __future__ import annotations

from pathlib import Path

import pytest

from vil_app.demo.synth import SynthConfig, SynthResult, generate_demo

TASK_NAMES = ("place_mug", "pour_mug", "place_bottle", "pour_bottle")


def small_config(task: str, seed: int = 1, rrd: bool = False) -> SynthConfig:
    return SynthConfig(task=task, seed=seed, resolution="160x144", speed=2.5, rrd=rrd)


@pytest.fixture(scope="session")
def synth_demos(tmp_path_factory: pytest.TempPathFactory) -> dict[str, SynthResult]:
    root = tmp_path_factory.mktemp("synth")
    return {t: generate_demo(small_config(t, rrd=(t == "pour_mug")), root / t) for t in TASK_NAMES}


@pytest.fixture(scope="session")
def synth_root(synth_demos: dict[str, SynthResult]) -> Path:
    return next(iter(synth_demos.values())).path.parent
