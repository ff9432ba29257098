"""A learned skill: what ``vil-app learn`` writes and ``vil-app execute`` loads.

A skill is a directory (written atomically by the learn pipeline)::

    skill.yaml      task, kind, categories, demos used, resolved config, versions, statistics
    gmm.npz         Riemannian GMM over the successful, task-relevant grasps T_canon_hand
    grasps.npz      those grasps, the hand query points X_h of the grasp pose descriptor and the
                    canonical source cloud P^c the GMM's frame belongs to
    placement.npz   R-NDF placement reference in the canonical frames (see PlacementReference)
    primitive.npz   the movement primitive of the palm (VMP, several demos -> covariance)
    learn.rrd       the Rerun recording of the learning run (not read back by ``load``)

All poses follow DESIGN.md (``T_<to>_<from>``, 4x4); "canonical" frames are the category's
canonical object frames (``get_category(name).canonical()``).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from vil_app.errors import VilError
from vil_app.grasping.rgmm import RGMM
from vil_app.io import atomic_save_npz, atomic_write_text
from vil_app.motion.vmp import VMP

SKILL_FORMAT_VERSION = 1
SKILL_FILE = "skill.yaml"
_FILES = ("skill.yaml", "gmm.npz", "grasps.npz", "placement.npz", "primitive.npz")


@dataclass(frozen=True, eq=False)
class PlacementReference:
    """R-NDF style placement reference, all in canonical frames.

    ``T_target_keypoint``: the keypoint frame (world axes of the demo at the closest region of
    source and target at t_T) expressed on the canonical target; ``T_target_source_goal``: the
    demonstrated relation (canonical source frame in the canonical target frame);
    ``query_points`` (Q, 3): the query set X in the keypoint frame; ``target_descriptors`` /
    ``source_descriptors`` (Q, D): MIMO point descriptors of the keypoint frame's queries on the
    demo target / source (averaged over demos after alignment); execution optimises a pose on the
    observed target (source) whose descriptors match them. ``target_cloud`` / ``source_cloud``:
    the canonical clouds the reference lives on."""

    T_target_keypoint: np.ndarray
    T_target_source_goal: np.ndarray
    query_points: np.ndarray
    target_descriptors: np.ndarray
    source_descriptors: np.ndarray
    target_cloud: np.ndarray
    source_cloud: np.ndarray
    n_demos: int = 1

    @property
    def T_source_keypoint(self) -> np.ndarray:
        """The keypoint frame in the canonical source frame (at the goal relation)."""
        return np.linalg.inv(self.T_target_source_goal) @ self.T_target_keypoint

    def to_arrays(self) -> dict[str, np.ndarray]:
        return {
            "T_target_keypoint": self.T_target_keypoint, "T_target_source_goal": self.T_target_source_goal,
            "query_points": self.query_points, "target_descriptors": self.target_descriptors,
            "source_descriptors": self.source_descriptors, "target_cloud": self.target_cloud,
            "source_cloud": self.source_cloud, "n_demos": np.int64(self.n_demos),
        }

    @classmethod
    def from_arrays(cls, d: Any) -> PlacementReference:
        return cls(**{k: np.array(d[k], dtype=np.float64) for k in (
            "T_target_keypoint", "T_target_source_goal", "query_points", "target_descriptors",
            "source_descriptors", "target_cloud", "source_cloud")}, n_demos=int(d["n_demos"]))


def check_candidate_counts(n_samples: int, n_exemplars: int) -> None:
    """GMM draws and fitted grasps per trial that make candidates (VilError otherwise); checked
    by ``run_execute`` before it writes anything."""
    if n_samples < 0 or n_exemplars < 0:
        raise VilError(f"grasp counts must be >= 0, got {n_samples} samples and {n_exemplars} exemplars")
    if n_samples + n_exemplars == 0:
        raise VilError("no grasp candidates: grasp_samples and skill_grasps are both 0")


@dataclass(frozen=True, eq=False)
class Skill:
    """Everything execution needs to do the demonstrated task on new objects."""

    task: str
    kind: str
    source_category: str
    target_category: str
    hand_side: str
    mimo_variant: str
    demos: tuple[str, ...]
    gmm: RGMM
    grasps: np.ndarray
    """(N, 4, 4) the successful, task-relevant grasps ``T_canon_hand`` the GMM was fitted to."""
    hand_query_points: np.ndarray
    """(Q, 3) query points X_h of the grasp pose descriptor, in the robot hand frame."""
    canonical_cloud: np.ndarray
    """(N, 3) points on the canonical source object P^c (the GMM's frame)."""
    placement: PlacementReference
    primitive: VMP
    grasp_phase: float
    """Phase of the grasp in the primitive (mean over demos)."""
    config: dict[str, Any] = field(default_factory=dict)
    versions: dict[str, Any] = field(default_factory=dict)
    statistics: dict[str, Any] = field(default_factory=dict)

    def sample_grasps(self, n: int, rng: np.random.Generator) -> np.ndarray:
        """``n`` grasps ``T_canon_hand`` (n, 4, 4) drawn from the GMM."""
        return self.gmm.sample(n, rng)

    def candidate_grasps(self, n_samples: int, n_exemplars: int, rng: np.random.Generator) -> np.ndarray:
        """Grasp candidates ``T_canon_hand`` for execution: up to ``n_exemplars`` of the grasps
        the GMM was fitted to (evenly spread over them) followed by ``n_samples`` GMM draws.

        The fitted grasps held in learn's trials; draws between the GMM's modes often do not
        (on the canonical mug, 24 place_mug grasps held 0.88 of the time again, 40 draws 0.57)."""
        check_candidate_counts(n_samples, n_exemplars)
        k = min(n_exemplars, len(self.grasps))
        idx = np.unique(np.linspace(0, len(self.grasps) - 1, k).round().astype(int)) if k else np.zeros(0, int)
        return np.concatenate([self.grasps[idx], self.sample_grasps(n_samples, rng)]) if n_samples else self.grasps[idx]

    # ------------------------------------------------------------------ io
    def save(self, path: str | Path) -> Path:
        """Write the skill files into the (existing, usually temporary) directory ``path``.

        The learn pipeline calls this inside ``atomic_dir`` so that a skill is never half written."""
        path = Path(path)
        path.mkdir(parents=True, exist_ok=True)
        self.gmm.save(path / "gmm.npz")
        atomic_save_npz(path / "grasps.npz", grasps=self.grasps, hand_query_points=self.hand_query_points,
                        canonical_cloud=self.canonical_cloud)
        atomic_save_npz(path / "placement.npz", **self.placement.to_arrays())
        self.primitive.save(path / "primitive.npz")
        meta = {
            "skill_format_version": SKILL_FORMAT_VERSION,
            "task": self.task, "kind": self.kind, "source_category": self.source_category,
            "target_category": self.target_category, "hand_side": self.hand_side,
            "mimo_variant": self.mimo_variant, "demos": list(self.demos),
            "grasp_phase": float(self.grasp_phase),
            "gmm": {"components": self.gmm.n_components, "samples": self.gmm.n_samples,
                    "bic": {int(k): float(v) for k, v in self.gmm.bic.items()}},
            "versions": self.versions, "statistics": _plain(self.statistics), "config": self.config,
        }
        atomic_write_text(path / SKILL_FILE, yaml.safe_dump(meta, sort_keys=False, default_flow_style=None))
        return path

    @classmethod
    def load(cls, path: str | Path) -> Skill:
        """Load a skill directory; a missing file or another format version is a VilError."""
        path = Path(path)
        if not path.is_dir():
            raise VilError(f"skill directory {path} does not exist; learn one with `vil-app learn DEMO_DIR --out {path}`")
        missing = [n for n in _FILES if not (path / n).is_file()]
        if missing:
            raise VilError(f"{path} is not a complete skill (missing {', '.join(missing)}); re-run `vil-app learn`")
        try:
            meta = yaml.safe_load((path / SKILL_FILE).read_text())
        except yaml.YAMLError as e:
            raise VilError(f"{path / SKILL_FILE} is not valid YAML ({e}); re-run `vil-app learn`") from None
        if not isinstance(meta, dict):
            raise VilError(f"{path / SKILL_FILE} must hold a mapping; re-run `vil-app learn`")
        ver = meta.get("skill_format_version")
        if ver != SKILL_FORMAT_VERSION:
            raise VilError(f"{path}: skill format version {ver} is not {SKILL_FORMAT_VERSION} (this vil-app); "
                           "re-learn it with `vil-app learn`")
        with np.load(path / "grasps.npz") as z:
            grasps = np.array(z["grasps"], dtype=np.float64)
            hq = np.array(z["hand_query_points"], dtype=np.float64)
            pc = np.array(z["canonical_cloud"], dtype=np.float64)
        with np.load(path / "placement.npz") as z:
            placement = PlacementReference.from_arrays(z)
        try:
            return cls(
                task=str(meta["task"]), kind=str(meta["kind"]), source_category=str(meta["source_category"]),
                target_category=str(meta["target_category"]), hand_side=str(meta["hand_side"]),
                mimo_variant=str(meta["mimo_variant"]), demos=tuple(meta["demos"]),
                gmm=RGMM.load(path / "gmm.npz"), grasps=grasps, hand_query_points=hq, canonical_cloud=pc,
                placement=placement, primitive=VMP.load(path / "primitive.npz"),
                grasp_phase=float(meta["grasp_phase"]), config=meta.get("config", {}),
                versions=meta.get("versions", {}), statistics=meta.get("statistics", {}),
            )
        except KeyError as e:
            raise VilError(f"{path / SKILL_FILE} lacks the key {e}; re-run `vil-app learn`") from None


def _plain(v: Any) -> Any:
    """YAML-friendly copy (numpy scalars/arrays to Python)."""
    if isinstance(v, dict):
        return {str(k): _plain(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_plain(x) for x in v]
    if isinstance(v, np.ndarray):
        return v.tolist()
    if isinstance(v, np.generic):
        return v.item()
    return v


def load_skill(path: str | Path) -> Skill:
    """Shorthand for ``Skill.load``."""
    return Skill.load(path)
