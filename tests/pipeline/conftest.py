"""Shared by the pipeline tests, made once per session: a tiny synthetic pour_mug demo, real but
untrained (seeded) MIMO networks in the shipped checkpoint format, and `learn` run on that demo
with tiny settings. The learn and demo-scene tests read the same learned skill."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import pytest
import torch

from vil_app.config import load_config, to_dict
from vil_app.mimo.dataset import DataConfig
from vil_app.mimo.model import MimoNet, ModelConfig
from vil_app.mimo.train import TrainConfig
from vil_app.pipeline.learn import LearnConfig, LearnResult, learn

TINY_LEARN = (
    "candidates.n_candidates=40", "discriminate.top_k=12", "discriminate.n_starts=4", "discriminate.iters=20",
    "discriminate.n_perturb=2", "discriminate.n_closing_queries=32", "placement.n_starts=2", "placement.iters=10",
    "placement.n_queries=64", "sim.record_trials=2", "sim.relevance=grasp", "gmm.robust_copies=2",
    "reconstruction.mise.resolution_0=8", "reconstruction.n_points=500", "gmm.k_max=2", "gmm.n_init=2",
    "gmm.instance_trials=2",
)


@dataclass(frozen=True)
class TinyWorld:
    """Where the shared demo and weights are, and the tiny learn settings."""

    root: Path
    weights: Path
    demo: Path
    overrides: tuple[str, ...] = TINY_LEARN

    def config(self, *extra: str, weights: Path | None = None) -> LearnConfig:
        return load_config(LearnConfig, None, [f"mimo_weights_dir={weights or self.weights}", *self.overrides, *extra])

    @staticmethod
    def write_untrained_weights(folder: Path, category: str, seed: int = 0) -> Path:
        """A seeded, untrained MimoNet saved as ``<category>_mimo4.pt`` with empty meta."""
        torch.manual_seed(seed)
        net = MimoNet(ModelConfig())
        folder.mkdir(parents=True, exist_ok=True)
        path = folder / f"{category}_mimo4.pt"
        torch.save({"config": to_dict(TrainConfig(data=DataConfig(category=category))),
                    "state": net.state_dict(), "meta": {}}, path)
        return path


@pytest.fixture(scope="session")
def tiny(tmp_path_factory: pytest.TempPathFactory) -> TinyWorld:
    from vil_app.demo.synth import SynthConfig, generate_demo

    root = tmp_path_factory.mktemp("tiny_learn")
    weights = root / "weights"
    for c in ("mug", "bowl"):
        TinyWorld.write_untrained_weights(weights, c)
    demo = generate_demo(SynthConfig(task="pour_mug", seed=1, resolution="320x288", speed=3.0, rrd=False),
                         root / "pour_mug").path
    return TinyWorld(root, weights, demo)


@pytest.fixture(scope="session")
def tiny_learned(tiny: TinyWorld) -> LearnResult:
    """The first `learn` of the tiny demo (nothing cached), into ``<root>/skill``. Tests that
    change that folder (cached reruns, --force) keep its skill valid; others copy it first."""
    return learn([tiny.demo], tiny.config(), tiny.root / "skill")
