"""Learn's instance trials: the grasps the GMM would be fitted to, tried on other instances of
the source category (the procedural training split, never the demo's object or a test one).

A grasp that held on the canonical object can still sit where the next mug has no handle: on
pour_mug's 21 GMM grasps of 2026-12-24, tried with the pour's turn on 5 train and 5 test mugs
(each in its own canonical frame, i.e. a perfect object frame), the success rates per grasp
ran from 0.4 to 1.0 and the train rate predicted the test rate (correlation 0.77). With the GMM
fitted to those that held on 3 of 4 training mugs, its draws held more often on test mugs, but
the robot did not do better (``GmmConfig.instance_trials``, off by default, has the numbers).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from vil_app.io import atomic_save_npz
from vil_app.sim.grasp_trial import GraspTrialConfig, run_instance_grasp_trials


@dataclass(frozen=True, eq=False)
class InstanceTrials:
    """Which grasp held on which instance: ``success`` ``(N grasps, M instances)``."""

    success: np.ndarray
    instances: tuple[str, ...]

    @property
    def rate(self) -> np.ndarray:
        """Per grasp, the fraction of the instances it held."""
        return self.success.mean(axis=1) if self.success.shape[1] else np.ones(len(self.success))

    def save(self, d: Path) -> None:
        atomic_save_npz(d / "instances.npz", success=self.success, instances=np.array(self.instances))

    @classmethod
    def load(cls, d: Path) -> InstanceTrials:
        with np.load(d / "instances.npz") as z:
            return cls(np.array(z["success"], dtype=bool), tuple(str(n) for n in z["instances"]))


def run_instance_trials(category: str, poses: np.ndarray, trial_cfg: GraspTrialConfig, n_instances: int,
                        seed: int, workers: int, task_turn: np.ndarray | None) -> InstanceTrials:
    """The grasps ``poses`` (canonical frame) on the first ``n_instances`` training instances of
    ``category`` (fixed ones, so their collision pieces are computed once per machine)."""
    from vil_app.objects import get_category

    cat = get_category(category)
    objs = tuple(cat.sample("train", j) for j in range(n_instances))
    success = run_instance_grasp_trials(objs, poses, trial_cfg, seed=seed, workers=workers, task_turn=task_turn)
    return InstanceTrials(success, tuple(o.name for o in objs))


def keep_robust(rate: np.ndarray, min_rate: float, min_kept: int) -> np.ndarray:
    """Mask of the grasps that held on at least ``min_rate`` of the instances; where fewer than
    ``min_kept`` did, the ``min_kept`` best (ties: the earlier grasp, i.e. the task-relevant
    grasp before its perturbed copies)."""
    rate = np.asarray(rate, dtype=np.float64)
    keep = rate >= min_rate - 1e-9
    if keep.sum() < min(min_kept, len(rate)):
        best = np.argsort(-rate, kind="stable")[:min_kept]
        keep = np.zeros(len(rate), bool)
        keep[best] = True
    return keep
