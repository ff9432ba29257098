"""Ground truth of a synthetic demo, stored in ``DEMO/ground_truth/``. Only tests and benchmarks
read it; learning and execution never do.

```
ground_truth/
  hand.npz         T_world_wrist (N,4,4), T_world_palm (N,4,4), joints (N,20), keypoints_world (N,21,3)
  objects.npz      T_world_source (N,4,4), T_world_target (N,4,4)
  events.yaml      side, grasp_type, t_grasp, t_release, T_obj_palm (source frame <- palm at t_grasp)
  instances.yaml   per role (source, target): category, name, split, index, seed, params, keypoints
  source.ply       source mesh in its canonical frame
  target.ply       target mesh in its canonical frame
```
``t_grasp``: first frame the fingers hold the object (it moves with the palm from there on);
``t_release``: first frame the task relation is reached (placed and let go, or pouring).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import trimesh
import yaml

from vil_app.errors import VilError
from vil_app.io import atomic_path, atomic_save_npz, atomic_write_text

GT_DIR = "ground_truth"
ROLES: tuple[str, ...] = ("source", "target")


@dataclass(frozen=True, eq=False)
class GTObject:
    """One object of the scene: its instance identity, canonical mesh and semantic keypoints."""

    role: str
    category: str
    name: str
    split: str
    index: int
    seed: int
    params: dict[str, float]
    keypoints: dict[str, np.ndarray]
    mesh: trimesh.Trimesh


@dataclass(frozen=True, eq=False)
class GroundTruth:
    """Everything the generator knows about a synthetic demo, per frame where it changes."""

    side: str
    grasp_type: str
    T_world_wrist: np.ndarray
    T_world_palm: np.ndarray
    joints: np.ndarray
    keypoints_world: np.ndarray
    T_world_source: np.ndarray
    T_world_target: np.ndarray
    t_grasp: int
    t_release: int
    T_obj_palm: np.ndarray
    source: GTObject
    target: GTObject

    @property
    def n_frames(self) -> int:
        return len(self.T_world_wrist)


def _mat(T: np.ndarray) -> list[list[float]]:
    return [[float(x) for x in row] for row in np.asarray(T)]


def write_ground_truth(demo_dir: Path, gt: GroundTruth) -> None:
    """Write ``demo_dir/ground_truth/`` (each file atomically)."""
    d = Path(demo_dir) / GT_DIR
    d.mkdir(parents=True, exist_ok=True)
    atomic_save_npz(d / "hand.npz", T_world_wrist=gt.T_world_wrist, T_world_palm=gt.T_world_palm,
                    joints=gt.joints, keypoints_world=gt.keypoints_world)
    atomic_save_npz(d / "objects.npz", T_world_source=gt.T_world_source, T_world_target=gt.T_world_target)
    events = {"side": gt.side, "grasp_type": gt.grasp_type, "t_grasp": int(gt.t_grasp),
              "t_release": int(gt.t_release), "T_obj_palm": _mat(gt.T_obj_palm)}
    atomic_write_text(d / "events.yaml", yaml.safe_dump(events, sort_keys=False, default_flow_style=None))
    inst: dict[str, Any] = {}
    for obj in (gt.source, gt.target):
        inst[obj.role] = {
            "category": obj.category, "name": obj.name, "split": obj.split, "index": int(obj.index),
            "seed": int(obj.seed), "params": {k: float(v) for k, v in obj.params.items()},
            "keypoints": {k: [float(x) for x in v] for k, v in obj.keypoints.items()},
        }
        with atomic_path(d / f"{obj.role}.ply") as tmp:
            obj.mesh.export(tmp, file_type="ply")
    atomic_write_text(d / "instances.yaml", yaml.safe_dump(inst, sort_keys=False, default_flow_style=None))


def has_ground_truth(demo_dir: Path) -> bool:
    return (Path(demo_dir) / GT_DIR / "events.yaml").is_file()


def load_ground_truth(demo_dir: Path) -> GroundTruth:
    """Read ``demo_dir/ground_truth/`` (VilError if it is missing, e.g. for a real recording)."""
    d = Path(demo_dir) / GT_DIR
    needed = ["hand.npz", "objects.npz", "events.yaml", "instances.yaml", "source.ply", "target.ply"]
    missing = [n for n in needed if not (d / n).is_file()]
    if missing:
        raise VilError(f"{d} lacks {', '.join(missing)}: only synthetic demos from `vil-app synth-demo` have ground truth")
    with np.load(d / "hand.npz") as z:
        hand = {k: np.asarray(z[k]) for k in z.files}
    with np.load(d / "objects.npz") as z:
        objs = {k: np.asarray(z[k]) for k in z.files}
    events = yaml.safe_load((d / "events.yaml").read_text())
    inst = yaml.safe_load((d / "instances.yaml").read_text())
    objects = {}
    for role in ROLES:
        i = inst[role]
        mesh = trimesh.load(d / f"{role}.ply", force="mesh", process=False)
        objects[role] = GTObject(
            role=role, category=i["category"], name=i["name"], split=i["split"], index=int(i["index"]),
            seed=int(i["seed"]), params={k: float(v) for k, v in i["params"].items()},
            keypoints={k: np.asarray(v, dtype=np.float64) for k, v in i["keypoints"].items()}, mesh=mesh,
        )
    return GroundTruth(
        side=events["side"], grasp_type=events["grasp_type"],
        T_world_wrist=hand["T_world_wrist"], T_world_palm=hand["T_world_palm"], joints=hand["joints"],
        keypoints_world=hand["keypoints_world"], T_world_source=objs["T_world_source"],
        T_world_target=objs["T_world_target"], t_grasp=int(events["t_grasp"]), t_release=int(events["t_release"]),
        T_obj_palm=np.asarray(events["T_obj_palm"], dtype=np.float64),
        source=objects["source"], target=objects["target"],
    )
