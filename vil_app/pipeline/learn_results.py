"""Results of the ``vil-app learn`` stages, each saved to and reloaded from its stage cache
directory (``<out>/stages/<name>/``, see ``vil_app.pipeline.stages``)."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import trimesh

from vil_app.grasping.antipodal import GraspCandidates
from vil_app.grasping.rgmm import RGMM
from vil_app.io import atomic_save_npz
from vil_app.pipeline.skill import Skill
from vil_app.pipeline.stages import StageRecord
from vil_app.sim.grasp_trial import SimTrace


@dataclass(frozen=True, eq=False)
class Reconstruction:
    """World-frame meshes and P_r clouds of the demo's source (t_g, t_T) and target (t_T)."""

    source_mesh: trimesh.Trimesh
    target_mesh: trimesh.Trimesh
    source_points_tg: np.ndarray
    source_points_tT: np.ndarray
    target_points_tT: np.ndarray
    seconds: float = 0.0
    target_method: str = "mimo"
    """How the target was completed: 'mimo' or 'template' (``pipeline.target_completion``)."""
    T_world_canon_target: np.ndarray = field(default_factory=lambda: np.full((4, 4), np.nan))
    """The canonical target frame placed by the template fit (NaN: transferred with MIMO)."""

    def save(self, d: Path) -> None:
        self.source_mesh.export(d / "source_mesh.ply")
        self.target_mesh.export(d / "target_mesh.ply")
        atomic_save_npz(d / "points.npz", source_tg=self.source_points_tg, source_tT=self.source_points_tT,
                        target_tT=self.target_points_tT, seconds=np.float64(self.seconds),
                        target_method=np.array(self.target_method), T_world_canon_target=self.T_world_canon_target)

    @classmethod
    def load(cls, d: Path) -> Reconstruction:
        with np.load(d / "points.npz") as z:
            return cls(_load_mesh(d / "source_mesh.ply"), _load_mesh(d / "target_mesh.ply"),
                       np.array(z["source_tg"]), np.array(z["source_tT"]), np.array(z["target_tT"]),
                       float(z["seconds"]), str(z["target_method"]), np.array(z["T_world_canon_target"]))


@dataclass(frozen=True, eq=False)
class References:
    """Reference descriptors of one demo.

    ``T_world_robothand``: the retargeted demo grasp (world frame at t_g); ``grasp_descriptor``
    (Q, D) its pose descriptor on the source P_r; ``T_world_keypoint`` the keypoint frame at t_T;
    ``T_target_keypoint`` / ``T_source_keypoint`` the same frame transferred onto the canonical
    target / source (MIMO); ``T_target_source_goal`` = T_target_keypoint inv(T_source_keypoint);
    ``target_descriptors`` / ``source_descriptors`` (Q, D) of the keypoint queries on the demo;
    ``T_world_canon_source`` the canonical source's frame registered on the demo source at t_g
    (NaN with ``placement.method = keypoint``)."""

    T_world_humanpalm: np.ndarray
    T_world_robothand: np.ndarray
    backoff: float
    collision_free: bool
    grasp_descriptor: np.ndarray
    T_world_keypoint: np.ndarray
    T_target_keypoint: np.ndarray
    T_source_keypoint: np.ndarray
    T_target_source_goal: np.ndarray
    target_descriptors: np.ndarray
    source_descriptors: np.ndarray
    placement_losses: np.ndarray  # (2,) target, source transfer losses
    T_world_canon_source: np.ndarray

    def save(self, d: Path) -> None:
        atomic_save_npz(d / "references.npz", **{f.name: np.asarray(getattr(self, f.name)) for f in dataclasses.fields(self)})

    @classmethod
    def load(cls, d: Path) -> References:
        with np.load(d / "references.npz") as z:
            kw = {f.name: np.array(z[f.name]) for f in dataclasses.fields(cls)}
        kw["backoff"] = float(kw["backoff"])
        kw["collision_free"] = bool(kw["collision_free"])
        return cls(**kw)


@dataclass(frozen=True, eq=False)
class Fusion:
    """The fused candidate set of all demos on the canonical source: ``poses`` (N, 4, 4)
    ``T_canon_hand``, ``origin`` per pose ('discriminated' / 'transferred' / 'registered' / 'perturbed'),
    ``demo`` index, ``similarity`` (negative mean L1 descriptor distance to that demo's grasp,
    higher = more similar); ``candidate_distance`` (D, M): every candidate's distance to each
    demo grasp; ``query_points`` (Q, 3) the hand-frame queries X_h; ``transfer_losses`` (D,)."""

    poses: np.ndarray
    origin: np.ndarray
    demo: np.ndarray
    similarity: np.ndarray
    candidate_distance: np.ndarray
    query_points: np.ndarray
    transfer_losses: np.ndarray

    def save(self, d: Path) -> None:
        atomic_save_npz(d / "fusion.npz", poses=self.poses, origin=self.origin.astype("U16"), demo=self.demo,
                        similarity=self.similarity, candidate_distance=self.candidate_distance,
                        query_points=self.query_points, transfer_losses=self.transfer_losses)

    @classmethod
    def load(cls, d: Path) -> Fusion:
        with np.load(d / "fusion.npz") as z:
            return cls(np.array(z["poses"]), np.array(z["origin"]).astype(str), np.array(z["demo"]),
                       np.array(z["similarity"]), np.array(z["candidate_distance"]), np.array(z["query_points"]),
                       np.array(z["transfer_losses"]))


@dataclass(frozen=True, eq=False)
class TrialOutcomes:
    """``success`` (N,), ``reason`` (N,) per simulated pose; ``traces`` of the recorded trials
    (index -> SimTrace); ``tested`` (N,) whether the pose was simulated at all."""

    success: np.ndarray
    reason: np.ndarray
    tested: np.ndarray
    seconds: float
    traces: dict[int, SimTrace] = field(default_factory=dict)

    def save(self, d: Path) -> None:
        arrays: dict[str, np.ndarray] = {"success": self.success, "reason": self.reason.astype("U40"),
                                         "tested": self.tested, "seconds": np.float64(self.seconds),
                                         "trace_ids": np.array(sorted(self.traces), dtype=np.int64)}
        for i, tr in self.traces.items():
            arrays[f"t{i}_times"] = tr.times
            arrays[f"t{i}_palm"] = tr.T_world_palm
            arrays[f"t{i}_obj"] = tr.T_world_obj
        atomic_save_npz(d / "trials.npz", **arrays)

    @classmethod
    def load(cls, d: Path) -> TrialOutcomes:
        with np.load(d / "trials.npz") as z:
            traces = {int(i): SimTrace(np.array(z[f"t{i}_times"]), np.array(z[f"t{i}_palm"]), np.array(z[f"t{i}_obj"]),
                                       np.zeros((0, 14)), {}, ()) for i in z["trace_ids"]}
            return cls(np.array(z["success"]), np.array(z["reason"]).astype(str), np.array(z["tested"]),
                       float(z["seconds"]), traces)

    def counts(self) -> dict[str, int]:
        r = self.reason[self.tested]
        names, n = np.unique(r, return_counts=True)
        return {str(a): int(b) for a, b in zip(names, n)}


@dataclass(frozen=True, eq=False)
class GmmStage:
    gmm: RGMM
    poses: np.ndarray  # the fitted grasps
    indices: np.ndarray  # into the fused set

    def save(self, d: Path) -> None:
        self.gmm.save(d / "gmm.npz")
        atomic_save_npz(d / "fitted.npz", poses=self.poses, indices=self.indices)

    @classmethod
    def load(cls, d: Path) -> GmmStage:
        with np.load(d / "fitted.npz") as z:
            return cls(RGMM.load(d / "gmm.npz"), np.array(z["poses"]), np.array(z["indices"]))


@dataclass(frozen=True, eq=False)
class LearnResult:
    """What ``learn`` returns: the skill, where it was written, per-stage records."""

    skill: Skill
    skill_dir: Path
    rrd_path: Path
    records: list[StageRecord]
    seconds: float


def _load_mesh(p: Path) -> trimesh.Trimesh:
    m = trimesh.load(p, force="mesh", process=False)
    return trimesh.Trimesh(np.asarray(m.vertices), np.asarray(m.faces), process=False)


def _save_candidates(c: GraspCandidates, d: Path) -> None:
    atomic_save_npz(d / "candidates.npz", poses=c.poses, scores=c.scores, contacts=c.contacts, widths=c.widths,
                    n_valid=np.int64(c.n_valid), n_tried=np.int64(c.n_tried), thumb_preshape=np.float64(c.thumb_preshape))


def _load_candidates(d: Path) -> GraspCandidates:
    with np.load(d / "candidates.npz") as z:
        return GraspCandidates(np.array(z["poses"]), np.array(z["scores"]), np.array(z["contacts"]),
                               np.array(z["widths"]), int(z["n_valid"]), int(z["n_tried"]), float(z["thumb_preshape"]))
