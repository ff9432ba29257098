"""The perception stage's output: everything the video says about the demonstration.

Saved as a directory (written atomically): ``demonstration.yaml`` (task, timings, scalar poses,
the resolved config), ``arrays.npz`` (per-frame hand and object tracks, clouds), ``masks.npz``
(bit-packed object masks) and ``vmp.npz`` (the movement primitive).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from vil_app.errors import VilError
from vil_app.io import atomic_dir, atomic_save_npz, atomic_write_text
from vil_app.motion.vmp import VMP

FORMAT_VERSION = 1
_ARRAYS = (
    "T_world_cam", "T_world_table",
    "T_world_palm", "T_world_wrist", "joints", "keypoints", "hand_confidence", "hand_observed",
    "T_world_source", "T_world_target", "source_visible", "target_visible",
    "source_cloud_tg", "source_cloud_tT", "target_cloud_tg", "target_cloud_tT",
)
_POSES = ("T_world_source_tg", "T_world_target_tT", "T_source_palm", "source_motion", "T_target_source_tT")


@dataclass(frozen=True, eq=False)
class Demonstration:
    """Hand poses in all frames, t_g and t_T, the grasp pose, segmented clouds and the movement
    primitive of one demonstration. Poses are 4x4 ``T_<to>_<from>``; the palm frame follows
    docs/hand_frame.md. Frames where the hand was not observed hold interpolated poses
    (``hand_observed`` False)."""

    task: str
    kind: str
    source_category: str
    target_category: str
    fps: float
    n_frames: int
    hand_side: str
    image_size: tuple[int, int]
    """(width, height) of the video."""
    T_world_cam: np.ndarray
    T_world_table: np.ndarray
    """Table frame: origin on the table plane, +z its upward normal."""
    T_world_palm: np.ndarray
    """(N, 4, 4) palm frame per frame."""
    T_world_wrist: np.ndarray
    joints: np.ndarray
    """(N, 20) finger joint angles (``human_hand`` layout)."""
    keypoints: np.ndarray
    """(N, 21, 3) world keypoints, MANO order."""
    hand_confidence: np.ndarray
    hand_observed: np.ndarray
    T_world_source: np.ndarray
    """(N, 4, 4) the source frame (see ``T_world_source_tg``) through the video."""
    T_world_target: np.ndarray
    source_visible: np.ndarray
    """(N,) observed source points per frame."""
    target_visible: np.ndarray
    source_masks: np.ndarray
    """(N, H, W) bool visible pixels of the source."""
    target_masks: np.ndarray
    t_g: int
    """Grasp frame."""
    t_T: int
    """Release / final frame of the task motion."""
    T_world_source_tg: np.ndarray
    """The source's frame: world axes at the centroid of its fused cloud at t_g."""
    T_world_target_tT: np.ndarray
    """The target's frame: world axes at the centroid of its fused cloud at t_T."""
    T_source_palm: np.ndarray
    """The grasp: palm frame in the source frame at t_g (``T_obj_hand``)."""
    source_motion: np.ndarray
    """World-frame rigid motion of the source from t_g to t_T (registered clouds)."""
    T_target_source_tT: np.ndarray
    """The source's frame in the target's frame at t_T (the task relation)."""
    source_cloud_tg: np.ndarray
    source_cloud_tT: np.ndarray
    target_cloud_tg: np.ndarray
    target_cloud_tT: np.ndarray
    vmp: VMP
    """Movement primitive of the palm pose over the whole video (phase 1 = frame 0)."""
    grasp_phase: float
    """Phase of t_g in the primitive (its via-point)."""
    config: dict[str, Any] = field(default_factory=dict)
    timings: dict[str, float] = field(default_factory=dict)
    demo_path: str = ""

    @property
    def T_world_palm_tg(self) -> np.ndarray:
        return self.T_world_palm[self.t_g].copy()

    def phase_of(self, frame: int) -> float:
        return 1.0 - frame / max(1, self.n_frames - 1)

    def summary(self) -> dict[str, Any]:
        """Key figures for printing."""
        return {
            "task": self.task,
            "frames": self.n_frames,
            "hand observed": f"{int(self.hand_observed.sum())}/{self.n_frames}",
            "t_g": self.t_g,
            "t_T": self.t_T,
            "palm at t_g (m)": np.round(self.T_world_palm[self.t_g, :3, 3], 3).tolist(),
            "source points t_g / t_T": f"{len(self.source_cloud_tg)} / {len(self.source_cloud_tT)}",
            "target points t_g / t_T": f"{len(self.target_cloud_tg)} / {len(self.target_cloud_tT)}",
            "source motion (cm)": round(float(np.linalg.norm(self.source_motion[:3, 3])) * 100, 1),
            "source in target at t_T (cm)": np.round(self.T_target_source_tT[:3, 3] * 100, 1).tolist(),
        }

    # ------------------------------------------------------------------ io
    def save(self, path: str | Path) -> Path:
        """Write the demonstration directory atomically (replacing an older one)."""
        path = Path(path)
        with atomic_dir(path) as tmp:
            atomic_save_npz(tmp / "arrays.npz", **{k: np.asarray(getattr(self, k)) for k in _ARRAYS})
            H = self.source_masks.shape[1:]
            atomic_save_npz(tmp / "masks.npz", source=np.packbits(self.source_masks, axis=None),
                            target=np.packbits(self.target_masks, axis=None), shape=np.array([self.n_frames, *H]))
            self.vmp.save(tmp / "vmp.npz")
            meta = {
                "format_version": FORMAT_VERSION,
                "task": self.task, "kind": self.kind, "source_category": self.source_category,
                "target_category": self.target_category, "fps": float(self.fps), "n_frames": int(self.n_frames),
                "hand_side": self.hand_side, "image_size": [int(v) for v in self.image_size],
                "t_g": int(self.t_g), "t_T": int(self.t_T), "grasp_phase": float(self.grasp_phase),
                "demo_path": self.demo_path,
                **{k: [[float(x) for x in row] for row in getattr(self, k)] for k in _POSES},
                "timings": {k: float(v) for k, v in self.timings.items()},
                "config": self.config,
            }
            atomic_write_text(tmp / "demonstration.yaml", yaml.safe_dump(meta, sort_keys=False, default_flow_style=None))
        return path

    @classmethod
    def load(cls, path: str | Path) -> "Demonstration":
        path = Path(path)
        need = ["demonstration.yaml", "arrays.npz", "masks.npz", "vmp.npz"]
        missing = [n for n in need if not (path / n).is_file()]
        if missing:
            raise VilError(f"{path} is not a saved demonstration (missing {', '.join(missing)}); "
                           "make one with `vil-app perceive DEMO_DIR --out DIR`")
        meta = yaml.safe_load((path / "demonstration.yaml").read_text())
        if meta.get("format_version") != FORMAT_VERSION:
            raise VilError(f"{path}: demonstration format {meta.get('format_version')} is not {FORMAT_VERSION}; "
                           "re-run `vil-app perceive`")
        with np.load(path / "arrays.npz") as z:
            arrays = {k: np.asarray(z[k]) for k in _ARRAYS}
        with np.load(path / "masks.npz") as z:
            shape = tuple(int(v) for v in z["shape"])
            n = int(np.prod(shape))
            masks = {k: np.unpackbits(z[k], count=n).astype(bool).reshape(shape) for k in ("source", "target")}
        return cls(
            task=meta["task"], kind=meta["kind"], source_category=meta["source_category"],
            target_category=meta["target_category"], fps=float(meta["fps"]), n_frames=int(meta["n_frames"]),
            hand_side=meta["hand_side"], image_size=tuple(meta["image_size"]),
            source_masks=masks["source"], target_masks=masks["target"],
            t_g=int(meta["t_g"]), t_T=int(meta["t_T"]),
            **{k: np.asarray(meta[k], dtype=np.float64) for k in _POSES},
            vmp=VMP.load(path / "vmp.npz"), grasp_phase=float(meta["grasp_phase"]),
            config=meta.get("config", {}), timings=meta.get("timings", {}), demo_path=meta.get("demo_path", ""),
            **arrays,
        )


def field_names() -> list[str]:
    return [f.name for f in dataclasses.fields(Demonstration)]
