"""Small generated demos shared by the perception tests (generated once per session)."""

from __future__ import annotations

from pathlib import Path

import pytest


@pytest.fixture(scope="session")
def small_demo(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A short pour_mug demo (320x288, ~38 frames) with ground truth."""
    from vil_app.demo.synth import SynthConfig, generate_demo

    out = tmp_path_factory.mktemp("perception_demo") / "pour_mug_small"
    generate_demo(SynthConfig(task="pour_mug", seed=5, speed=2.0, rrd=False), out)
    return out


@pytest.fixture(scope="session")
def perceived(small_demo: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """`vil-app perceive` run once on the small demo; returns its output directory."""
    from typer.testing import CliRunner

    from vil_app.cli import app

    out = tmp_path_factory.mktemp("perceived") / "out"
    res = CliRunner().invoke(app, ["perceive", str(small_demo), "--out", str(out)])
    assert res.exit_code == 0, res.output + repr(res.exception)
    return out
