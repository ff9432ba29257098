"""What an execute trial produces: the stage results passed from stage to stage (``Seen``,
``Completed``, ``Candidates``, ``Executed``) and the reports written to ``report.json``."""

from __future__ import annotations

from collections import Counter
from dataclasses import asdict, dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np
import trimesh

from vil_app.pipeline.target_completion import TargetCompletion

if TYPE_CHECKING:
    from vil_app.perception.scene import TablePlane


@dataclass
class TrialReport:
    index: int
    source: str
    target: str
    grasp_success: bool = False
    rearrange_success: bool = False
    reason: str = ""
    timings: dict[str, float] = field(default_factory=dict)
    metrics: dict[str, Any] = field(default_factory=dict)


@dataclass
class ExecuteReport:
    skill: str
    task: str
    config: dict[str, Any]
    trials: list[TrialReport]

    @property
    def grasp_rate(self) -> float:
        return float(np.mean([t.grasp_success for t in self.trials])) if self.trials else 0.0

    @property
    def first_attempt_grasp_rate(self) -> float:
        """Grasp success of each trial's first attempt (the paper's protocol: one attempt)."""
        return float(np.mean([t.metrics.get("first_attempt_grasp_success", t.grasp_success) for t in self.trials])
                     ) if self.trials else 0.0

    @property
    def rearrange_rate(self) -> float:
        return float(np.mean([t.rearrange_success for t in self.trials])) if self.trials else 0.0

    def failure_reasons(self) -> dict[str, int]:
        return dict(Counter(t.reason for t in self.trials if not t.rearrange_success))

    def to_json(self) -> dict[str, Any]:
        return {
            "skill": self.skill, "task": self.task, "config": self.config,
            "grasp_success": self.grasp_rate, "first_attempt_grasp_success": self.first_attempt_grasp_rate,
            "rearrange_success": self.rearrange_rate,
            "failure_reasons": self.failure_reasons(), "trials": [asdict(t) for t in self.trials],
        }


@dataclass(frozen=True, eq=False)
class Seen:
    """What the head camera gave: the table and the two objects' partial clouds (world), roles
    assigned."""

    table: TablePlane
    T_wc: np.ndarray
    source: np.ndarray
    target: np.ndarray

    @property
    def table_plane(self) -> np.ndarray:
        """(4,) normal and offset."""
        return np.append(self.table.normal, self.table.offset)


@dataclass(frozen=True, eq=False)
class Completed:
    """The source reconstructed (its mesh and points sampled on it) and the target completed."""

    source_mesh: trimesh.Trimesh
    source: np.ndarray
    target: TargetCompletion


@dataclass(frozen=True, eq=False)
class Candidates:
    """The trial's grasp candidates on the observed source (world), best first in ``order``."""

    T_world_canon: np.ndarray
    """The source's canonical frame as transferred."""
    T: np.ndarray
    """(N, 4, 4) hand poses (backed off where needed, refined where scored below xi)."""
    turned_by: np.ndarray
    """(N, 4, 4) the world turn about a round source's axis applied to each (identity: none)."""
    round_source: bool
    losses: np.ndarray
    feasible: np.ndarray
    p: np.ndarray
    """Evaluator success probabilities (NaN without an evaluator)."""
    order: np.ndarray


@dataclass(frozen=True, eq=False)
class Executed:
    """After the motion: the hand goal as corrected in the hand, the source's pose before the
    grasp, and its pose in the palm right after the lift."""

    T_goal: np.ndarray
    T_obj_start: np.ndarray
    T_palm_obj_lifted: np.ndarray
