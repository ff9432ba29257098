"""``--scene demo``: the skill replayed on the demonstration's own objects, placed as in the video.

The objects are the learn run's MIMO reconstructions of the demo (``stages/reconstruction_<i>/``:
the source at t_g, the target at t_T, world frame of the demo) and the demo's table frame comes
from its perception stage (``stages/perception_<i>/demonstration/``). The source stands still
until the grasp, so its reconstruction at t_g is also where it stood at frame 0.

Each mesh is cut at the demo's table plane (a shape completion may reach below it); its largest
piece above the plane is kept (``notes`` say how much volume other pieces held), repaired into
one closed body of at most ``max_faces`` faces, and moved into a canonical-like frame:
+z = the table normal, origin at the centre of its base on its lowest point, a mug's handle
turned to +x (as ``vil_app.objects.mesh_import`` does for a user's mesh).

The demo's table frame is mapped onto the robot's table top by a rotation about the normal and
a translation: the rotation turns the demo camera's horizontal viewing direction to the robot's
+x (the robot's head then sees the layout as the video did); the translation puts the source's
base centre into ``TrialSceneConfig.source_region`` and, as far as that allows, the target's
into ``target_region``, with both footprints on the table. Per table axis, if no shift keeps
the source in its region and both objects on the table, the layout is shifted as a whole to
the table position nearest to the source's region (``TrialScene.notes`` says which case held).
Relative positions and yaws of the two objects are kept exactly.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import trimesh
import yaml

from vil_app.errors import VilError
from vil_app.geometry.se3 import invert_T, make_T
from vil_app.objects.base import CATEGORIES, ObjectInstance
from vil_app.objects.mesh_import import (
    _base_centre_xy,
    _heading_yaw,
    geometric_keypoints,
    repair_mesh,
)
from vil_app.perception.demonstration import Demonstration
from vil_app.pipeline.learn import STAGES_DIR
from vil_app.pipeline.trial_scene import TrialScene, TrialSceneConfig
from vil_app.sim.robot_sim import RobotSceneConfig

POSE_MODE = "demo"
_BELOW_TABLE_M = 0.002  # a mesh reaching further below the demo's table plane is cut there
_MIN_VOLUME_M3 = 1e-6


@dataclass(frozen=True)
class DemoSceneConfig:
    """How the demo's objects are turned into simulation bodies."""

    max_faces: int = 5000
    """Face budget of each mesh (CoACD decomposes it when the trial scene is built)."""
    repair_resolution: int = 64
    """Voxels along the longest side if a reconstruction must be remeshed into one body."""
    table_margin: float = 0.02
    """Minimum distance (m) of every object from the robot table's edges."""
    drop_height: float = 0.001
    """The objects' lowest point this far above the table top (as random trial scenes)."""
    max_overlap: float = 0.02
    """Largest shared volume of the two reconstructions (fraction of the smaller) tolerated;
    physics pushes such small overlaps apart."""


@dataclass(frozen=True, eq=False)
class DemoLayout:
    """The demo's objects and where they go: ``T_robot_demo`` maps the demo's world frame onto
    the robot's world (demo table plane -> robot table top); ``T_demo_source`` /
    ``T_demo_target`` are the instances' canonical frames in the demo's world."""

    source: ObjectInstance
    target: ObjectInstance
    T_robot_demo: np.ndarray
    T_demo_source: np.ndarray
    T_demo_target: np.ndarray
    T_world_source: np.ndarray
    T_world_target: np.ndarray
    notes: dict[str, str] = field(default_factory=dict)


# ------------------------------------------------------------------------------------ reading
def _skill_meta(skill_dir: Path) -> dict:
    f = skill_dir / "skill.yaml"
    if not skill_dir.is_dir():
        raise VilError(f"skill directory {skill_dir} does not exist; learn one with "
                       f"`vil-app learn DEMO_DIR --out {skill_dir}`")
    if not f.is_file():
        raise VilError(f"{skill_dir} is not a skill directory (no skill.yaml); learn one with "
                       f"`vil-app learn DEMO_DIR --out {skill_dir}`")
    try:
        meta = yaml.safe_load(f.read_text())
    except yaml.YAMLError as e:
        raise VilError(f"{f} is not valid YAML ({e}); re-run `vil-app learn`") from None
    if not isinstance(meta, dict) or not all(k in meta for k in ("source_category", "target_category", "demos")):
        raise VilError(f"{f} lacks source_category / target_category / demos; re-run `vil-app learn`")
    return meta


def demo_stage_paths(skill_dir: str | Path, demo_index: int = 0) -> tuple[Path, Path]:
    """The perception (``Demonstration``) and reconstruction stage folders of demo ``demo_index``."""
    d = Path(skill_dir) / STAGES_DIR
    return d / f"perception_{demo_index}" / "demonstration", d / f"reconstruction_{demo_index}"


def _load_demo_stages(skill_dir: Path, demo_index: int, meta: dict) -> tuple[Demonstration, trimesh.Trimesh,
                                                                             trimesh.Trimesh]:
    demos = list(meta["demos"])
    if not 0 <= demo_index < len(demos):
        raise VilError(f"{skill_dir} was learned from {len(demos)} demo(s); demo index {demo_index} is not one "
                       f"of 0..{len(demos) - 1}")
    perc, recon = demo_stage_paths(skill_dir, demo_index)
    need = [perc / "demonstration.yaml", perc / "arrays.npz", recon / "source_mesh.ply", recon / "target_mesh.ply"]
    missing = [str(p.relative_to(skill_dir)) for p in need if not p.is_file()]
    if missing:
        raise VilError(f"{skill_dir} lacks the demo stages that --scene demo replays ({', '.join(missing)}); "
                       f"re-run `vil-app learn {demos[demo_index]} --out {skill_dir}` (it keeps them under "
                       f"{STAGES_DIR}/)")
    dem = Demonstration.load(perc)
    if (dem.source_category, dem.target_category) != (meta["source_category"], meta["target_category"]):
        raise VilError(f"{perc} shows {dem.source_category} -> {dem.target_category} but the skill is "
                       f"{meta['source_category']} -> {meta['target_category']}: stale stage caches; re-run "
                       f"`vil-app learn {demos[demo_index]} --out {skill_dir} --force`")
    meshes = []
    for role in ("source", "target"):
        m = trimesh.load(recon / f"{role}_mesh.ply", force="mesh", process=False)
        if len(m.faces) == 0:
            raise VilError(f"{recon / (role + '_mesh.ply')} is empty; re-run `vil-app learn --force`")
        meshes.append(trimesh.Trimesh(np.asarray(m.vertices, np.float64), np.asarray(m.faces), process=False))
    return dem, meshes[0], meshes[1]


# ------------------------------------------------------------------------------------ objects
def _rot_z(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _is_clean_body(mesh: trimesh.Trimesh) -> bool:
    return bool(mesh.is_watertight and mesh.is_winding_consistent and mesh.body_count == 1)


def _above_table(mesh: trimesh.Trimesh, role: str, cfg: DemoSceneConfig) -> tuple[trimesh.Trimesh, float]:
    """The largest closed body of a reconstruction (table frame) above the table plane z = 0
    (each piece closed, repaired where needed, and cut at the plane if it reaches below it), and
    the fraction of the volume above the plane left out (other pieces)."""
    from vil_app.objects.procedural import manifold_to_trimesh, trimesh_to_manifold

    pieces: list[trimesh.Trimesh] = []
    for body in mesh.split(only_watertight=False):
        if body.bounds[1, 2] <= 0.0 or len(body.faces) < 4 or body.convex_hull.volume < _MIN_VOLUME_M3:
            continue
        closed = body if _is_clean_body(body) else repair_mesh(body, resolution=cfg.repair_resolution,
                                                                max_faces=4 * cfg.max_faces).mesh
        if closed.volume < 0:
            closed.invert()
        if closed.bounds[0, 2] >= -_BELOW_TABLE_M:
            pieces.append(closed)
            continue
        try:
            man = trimesh_to_manifold(closed)
        except ValueError:  # closed by its edges but pinched somewhere
            man = trimesh_to_manifold(repair_mesh(closed, resolution=cfg.repair_resolution,
                                                  max_faces=4 * cfg.max_faces).mesh)
        cut = manifold_to_trimesh(man.trim_by_plane([0.0, 0.0, 1.0], 0.0))
        if len(cut.faces):
            pieces += cut.split(only_watertight=False)
    pieces = [p for p in pieces if abs(p.volume) >= _MIN_VOLUME_M3]
    if not pieces:
        raise VilError(f"the demo's {role} reconstruction lies below the demo's table plane; the perception "
                       "stage's table or object clouds are wrong (check learn.rrd, then re-run "
                       "`vil-app learn --force`)")
    best = max(pieces, key=lambda p: abs(p.volume))
    return best, 1.0 - abs(best.volume) / sum(abs(p.volume) for p in pieces)


def demo_object(mesh_world: trimesh.Trimesh, T_world_table: np.ndarray, category: str, role: str,
                name: str, cfg: DemoSceneConfig = DemoSceneConfig()) -> tuple[ObjectInstance, np.ndarray, float]:
    """An ``ObjectInstance`` from a reconstruction in the demo's world frame, its canonical frame
    in that world (``T_world_obj``: upright along the table normal, origin at the base centre, a
    mug's handle at +x) and the fraction of the reconstruction's volume above the table left out
    (pieces apart from the largest). ``role`` (source / target) names it in error messages."""
    T_table_world = invert_T(T_world_table)
    m = mesh_world.copy()
    m.apply_transform(T_table_world)
    try:
        m, dropped = _above_table(m, role, cfg)
        m = repair_mesh(m, resolution=cfg.repair_resolution, max_faces=cfg.max_faces).mesh
        if m.body_count > 1:  # decimation can pinch off thin bits (e.g. a blob's flat fringe)
            m = max(m.split(only_watertight=False), key=lambda p: abs(p.volume))
    except (VilError, ValueError) as e:
        raise VilError(f"the demo's {role} reconstruction could not be made one closed body ({e}); re-run "
                       "`vil-app learn --force` or use --scene random") from None
    T_obj_table = np.eye(4)

    def move(A: np.ndarray) -> None:
        nonlocal T_obj_table
        m.apply_transform(A)
        T_obj_table = A @ T_obj_table

    c = _base_centre_xy(m)
    move(make_T(np.eye(3), [-c[0], -c[1], -m.bounds[0, 2]]))
    yaw = _heading_yaw(m, category)
    if yaw:
        move(make_T(_rot_z(yaw)))
        c = _base_centre_xy(m)
        move(make_T(np.eye(3), [-c[0], -c[1], 0.0]))
    if not _is_clean_body(m):
        raise VilError(f"the demo's {role} reconstruction could not be made one closed body; re-run "
                       "`vil-app learn --force` or use --scene random")
    part_names = tuple(CATEGORIES.get(category).PART_NAMES) if category in CATEGORIES else ("object",)
    inst = ObjectInstance(category=category, name=name, mesh=m, keypoints=geometric_keypoints(m, category),
                          params={}, split="demo", seed=0, part_names=part_names)
    return inst, T_world_table @ invert_T(T_obj_table), dropped


# ------------------------------------------------------------------------------------ layout
def _view_yaw(dem: Demonstration) -> float:
    """Yaw (table frame) of the demo camera's horizontal viewing direction."""
    T_wc = dem.T_world_cam if dem.T_world_cam.ndim == 2 else dem.T_world_cam[0]
    R_tw = dem.T_world_table[:3, :3].T
    f = R_tw @ T_wc[:3, 2]
    if np.linalg.norm(f[:2]) < 0.2:  # looking straight down: image up is "away from the viewer"
        f = R_tw @ -T_wc[:3, 1]
    return float(np.arctan2(f[1], f[0]))


def _interval(lo: float, hi: float) -> tuple[float, float] | None:
    return (lo, hi) if lo <= hi else None


def _meet(a: tuple[float, float] | None, b: tuple[float, float] | None) -> tuple[float, float] | None:
    if a is None or b is None:
        return None
    return _interval(max(a[0], b[0]), min(a[1], b[1]))


def _nearest(iv: tuple[float, float], to: tuple[float, float]) -> float:
    """The point of ``iv`` nearest to the interval ``to`` (its middle where they overlap)."""
    both = _meet(iv, to)
    if both is not None:
        return 0.5 * (both[0] + both[1])
    return iv[1] if iv[1] < to[0] else iv[0]


def _shift(src_xy: np.ndarray, tgt_xy: np.ndarray, lo_xy: np.ndarray, hi_xy: np.ndarray,
           scfg: TrialSceneConfig, tcfg: RobotSceneConfig, margin: float) -> tuple[np.ndarray, dict[str, str]]:
    """Translation of the rotated layout, chosen per table axis (see the module doc).

    ``src_xy`` / ``tgt_xy``: the base centres; ``lo_xy`` / ``hi_xy``: the bounds of both meshes
    (all in the rotated demo table frame)."""
    cx, cy = tcfg.table_centre_xy
    sx, sy = tcfg.table_size[:2]
    table = ((cx - sx / 2 + margin, cx + sx / 2 - margin), (cy - sy / 2 + margin, cy + sy / 2 - margin))
    sreg = (scfg.source_region[:2], scfg.source_region[2:])
    treg = (scfg.target_region[:2], scfg.target_region[2:])
    t = np.zeros(2)
    notes: dict[str, str] = {}
    for k, axis in enumerate("xy"):
        on_table = _interval(table[k][0] - lo_xy[k], table[k][1] - hi_xy[k])
        if on_table is None:
            raise VilError(f"the demo's layout is {hi_xy[k] - lo_xy[k]:.2f} m long along the robot's {axis} axis; "
                           f"it does not fit on the robot's table ({table[k][1] - table[k][0]:.2f} m usable)")
        src_in = (sreg[k][0] - src_xy[k], sreg[k][1] - src_xy[k])
        tgt_in = (treg[k][0] - tgt_xy[k], treg[k][1] - tgt_xy[k])
        feasible = _meet(on_table, src_in)
        if feasible is not None and _meet(feasible, tgt_in) is not None:
            t[k] = _nearest(feasible, tgt_in)
            notes[f"shift_{axis}"] = "source and target in their regions"
        elif feasible is not None:
            t[k] = _nearest(feasible, tgt_in)
            notes[f"shift_{axis}"] = "source in its region; target as near its region as the layout allows"
        else:
            t[k] = _nearest(on_table, src_in)
            notes[f"shift_{axis}"] = "layout shifted as a whole: on the table, as near the source region as it gets"
    return t, notes


def _overlap(a: trimesh.Trimesh, T_a: np.ndarray, b: trimesh.Trimesh, T_b: np.ndarray) -> float:
    """Volume shared by the two placed meshes, as a fraction of the smaller one's volume."""
    from vil_app.objects.procedural import trimesh_to_manifold

    ma, mb = a.copy(), b.copy()
    ma.apply_transform(T_a)
    mb.apply_transform(T_b)
    shared = (trimesh_to_manifold(ma) ^ trimesh_to_manifold(mb)).volume()
    return float(shared / min(a.volume, b.volume))


def demo_layout(skill_dir: str | Path, demo_index: int = 0, cfg: TrialSceneConfig | None = None,
                scene_cfg: DemoSceneConfig = DemoSceneConfig(),
                robot_scene: RobotSceneConfig | None = None) -> DemoLayout:
    """The demo's reconstructed objects and their placement on the robot's table (see the module
    doc); ``demo_trial_scene`` wraps it."""
    skill_dir = Path(skill_dir)
    cfg = cfg or TrialSceneConfig()
    robot_scene = robot_scene or RobotSceneConfig()
    meta = _skill_meta(skill_dir)
    dem, src_mesh, tgt_mesh = _load_demo_stages(skill_dir, demo_index, meta)
    T_wt = dem.T_world_table
    src, T_ds, drop_s = demo_object(src_mesh, T_wt, str(meta["source_category"]), "source", f"demo{demo_index}_source",
                            scene_cfg)
    tgt, T_dt, drop_t = demo_object(tgt_mesh, T_wt, str(meta["target_category"]), "target", f"demo{demo_index}_target",
                            scene_cfg)
    # rotate the demo table frame so the camera's view direction becomes +x
    view_yaw = _view_yaw(dem)
    R = make_T(_rot_z(-view_yaw))
    T_table_world = invert_T(T_wt)
    T_rs, T_rt = R @ T_table_world @ T_ds, R @ T_table_world @ T_dt  # rotated table frame <- objects
    pts = np.concatenate([trimesh.transform_points(src.mesh.vertices, T_rs),
                          trimesh.transform_points(tgt.mesh.vertices, T_rt)])
    t_xy, notes = _shift(T_rs[:2, 3], T_rt[:2, 3], pts[:, :2].min(0), pts[:, :2].max(0), cfg, robot_scene,
                         scene_cfg.table_margin)
    T_robot_table = make_T(np.eye(3), [t_xy[0], t_xy[1], cfg.table_height])
    drop = np.array([0.0, 0.0, scene_cfg.drop_height])

    def place(T_r: np.ndarray) -> np.ndarray:
        T = T_robot_table @ T_r
        T[2, 3] = cfg.table_height  # stood on the table: the canonical origin is the lowest point
        T[:3, 3] += drop
        return T

    T_ws, T_wt_ = place(T_rs), place(T_rt)
    shared = _overlap(src.mesh, T_ws, tgt.mesh, T_wt_)
    if shared > scene_cfg.max_overlap:
        raise VilError(f"the demo's reconstructed source and target overlap ({100 * shared:.0f} % of the smaller "
                       "one's volume) where they stood; the demo's objects were segmented or reconstructed "
                       f"wrongly (see mimo/demo_{demo_index} in learn.rrd); use --scene random")
    notes.update({
        "demo": str(meta["demos"][demo_index]),
        "view_yaw_deg": f"{np.degrees(view_yaw):.1f}",
        "source_xy": f"{T_ws[0, 3]:.3f}, {T_ws[1, 3]:.3f}",
        "target_xy": f"{T_wt_[0, 3]:.3f}, {T_wt_[1, 3]:.3f}",
        "faces": f"{len(src.mesh.faces)}, {len(tgt.mesh.faces)}",
    })
    for role, frac in (("source", drop_s), ("target", drop_t)):
        if frac > 0.005:
            notes[f"{role}_pieces_dropped"] = f"{100 * frac:.1f} % of the reconstruction's volume above the table"
    return DemoLayout(src, tgt, T_robot_table @ R @ T_table_world, T_ds, T_dt, T_ws, T_wt_, notes)


def demo_trial_scene(skill_dir: Path, demo_index: int = 0, cfg: TrialSceneConfig | None = None) -> TrialScene:
    """The trial scene of ``--scene demo``: demo ``demo_index``'s objects, reconstructed by the
    learn run, standing on the robot's table as at the video's first frame."""
    lay = demo_layout(skill_dir, demo_index, cfg)
    return TrialScene(lay.source, lay.target, lay.T_world_source, lay.T_world_target, POSE_MODE,
                      settle_with_physics=False, notes=lay.notes)
