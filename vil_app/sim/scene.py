"""SAPIEN physics-only scenes: CPU PhysX, a table, objects from our meshes.

Objects are convex-decomposed with CoACD (through SAPIEN's
``add_multiple_convex_collisions_from_file(..., decomposition="coacd")``). SAPIEN caches the
decomposition beside the mesh file, so meshes are written to ``cache_dir("coacd")`` keyed by a
hash of the mesh; the ``.coacd.ply`` cache never lands in the source tree. CoACD runs in a spawned
subprocess: scripts that build scenes need an ``if __name__ == "__main__":`` guard.
"""

from __future__ import annotations

import contextlib
import fcntl
import hashlib
import multiprocessing as mp
import os
import subprocess
import sys
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator

import numpy as np
import trimesh

from vil_app.errors import VilError
from vil_app.geometry.se3 import make_T, matrix_to_quat_wxyz, quat_wxyz_to_matrix
from vil_app.paths import cache_dir

with warnings.catch_warnings():
    warnings.simplefilter("ignore")
    import sapien


@dataclass(frozen=True)
class PhysicsConfig:
    """Physics settings shared by every SAPIEN scene we build."""

    timestep: float = 1.0 / 240.0  # s
    object_density: float = 1200.0  # kg/m^3 of the object's solid (shell) volume
    object_static_friction: float = 0.9
    object_dynamic_friction: float = 0.8
    hand_static_friction: float = 1.2  # rubber-like finger pads
    hand_dynamic_friction: float = 1.0
    table_friction: float = 0.6
    solver_position_iterations: int = 16
    solver_velocity_iterations: int = 2
    # CoACD settings: coarser than its defaults (about 25 s instead of 2 min for a mug on the
    # 2-core machine) with a wall error of a few millimetres
    coacd_threshold: float = 0.1
    coacd_max_hulls: int = 16
    coacd_resolution: int = 800
    coacd_preprocess_resolution: int = 25
    coacd_mcts_iterations: int = 40
    coacd_mcts_max_depth: int = 2
    coacd_mcts_nodes: int = 10
    convex_tolerance: float = 0.03  # a mesh within 3 % of its hull volume is used as one hull


def pose_from_T(T: np.ndarray) -> sapien.Pose:
    T = np.asarray(T, dtype=np.float64)
    return sapien.Pose(T[:3, 3].astype(np.float32), matrix_to_quat_wxyz(T[:3, :3]).astype(np.float32))


def T_from_pose(p: sapien.Pose) -> np.ndarray:
    return make_T(quat_wxyz_to_matrix(np.asarray(p.q, dtype=np.float64)), np.asarray(p.p, dtype=np.float64))


def make_scene(cfg: PhysicsConfig = PhysicsConfig()) -> sapien.Scene:
    """A CPU PhysX scene without a renderer (no Vulkan needed).

    Uses the PGS solver: with TGS (SAPIEN's default) the drive-controlled floating hand went
    numerically unstable when the fingers pressed a free object; PGS is stable and faster here.
    The setting is process-wide and applies to scenes created afterwards."""
    sapien.physx.set_scene_config(enable_tgs=False)
    scene = sapien.Scene([sapien.physx.PhysxCpuSystem()])
    scene.set_timestep(cfg.timestep)
    return scene


def mesh_hash(mesh: trimesh.Trimesh) -> str:
    h = hashlib.sha1()
    h.update(np.ascontiguousarray(mesh.vertices, dtype=np.float64).tobytes())
    h.update(np.ascontiguousarray(mesh.faces, dtype=np.int64).tobytes())
    return h.hexdigest()[:20]


def cached_mesh_file(mesh: trimesh.Trimesh) -> Path:
    """The mesh written once to ``cache_dir("coacd")/<hash>.obj`` (CoACD's cache sits beside it)."""
    path = cache_dir("coacd") / f"{mesh_hash(mesh)}.obj"
    if not path.exists():
        # a name of this process's own: two processes (learn's workers, a benchmark beside a run)
        # writing one temporary file left a truncated mesh, and CoACD failed on it
        tmp = path.with_suffix(f".{os.getpid()}.tmp.obj")
        mesh.export(tmp)
        tmp.replace(path)
    return path


def is_nearly_convex(mesh: trimesh.Trimesh, tol: float) -> bool:
    vol = abs(float(mesh.volume))
    hull = float(mesh.convex_hull.volume)
    return hull <= vol * (1.0 + tol)


WELD_GRID_M = 2e-4
COOK_JITTER_M = 1e-5
COOK_ATTEMPTS = 6

_COOK_CHECK = (
    "import sys, warnings\n"
    "warnings.simplefilter('ignore')\n"
    "import sapien\n"
    "m = sapien.physx.PhysxMaterial(0.5, 0.5, 0.0)\n"
    "sapien.physx.PhysxCollisionShapeConvexMesh.load_multiple(filename=sys.argv[1], scale=[1.0, 1.0, 1.0], material=m)\n"
)


def physx_cooks(path: str | Path) -> bool:
    """Whether PhysX cooks every convex piece of the mesh file ``path`` without crashing, tried
    once in a child process, the verdict cached beside the file (``.cooks``).

    Why a child process: PhysX's hull cooking segfaults on a few hulls and takes the whole
    process with it (4 of the 15 CoACD pieces of ``mug_test_0007``, each 50-140 vertices and
    5-45 cm^3; a 24-vertex subset of one crashed too, the same piece moved by its centroid or
    by 0.01 mm did not). Nothing we measured tells such a hull beforehand. A load that fails
    without crashing raises a VilError with PhysX's message."""
    path = Path(path)
    mark = Path(str(path) + ".cooks")
    if mark.exists() and mark.stat().st_mtime >= path.stat().st_mtime:
        return True
    r = subprocess.run([sys.executable, "-c", _COOK_CHECK, str(path)], capture_output=True, text=True, timeout=600)
    if r.returncode < 0:
        return False
    if r.returncode != 0:
        raise VilError(f"PhysX cannot load the collision geometry {path}: {r.stderr.strip()[-800:]}")
    mark.touch()
    return True


def _welded_hulls(mesh: trimesh.Trimesh, attempt: int) -> list[trimesh.Trimesh]:
    """Each connected piece of ``mesh`` welded on the ``WELD_GRID_M`` grid and re-hulled; from the
    second ``attempt`` on, the welded vertices are also moved by up to ``COOK_JITTER_M``
    (seeded by the attempt), which breaks the exact degeneracies the grid makes."""
    rng = np.random.default_rng([attempt, 1217])
    hulls = []
    for piece in mesh.split(only_watertight=False):
        v = np.unique(np.round(np.asarray(piece.vertices) / WELD_GRID_M) * WELD_GRID_M, axis=0)
        if len(v) < 4 or np.linalg.matrix_rank(v - v.mean(axis=0), tol=WELD_GRID_M) < 3:
            continue  # a piece flat on the grid: nothing to collide with
        if attempt > 0:
            v = v + rng.uniform(-COOK_JITTER_M, COOK_JITTER_M, size=v.shape)
        hulls.append(trimesh.convex.convex_hull(v))
    return hulls


def _write_cooking_hulls(mesh: trimesh.Trimesh, out: Path, what: str) -> str:
    """``_welded_hulls`` of ``mesh`` written to ``out``: the first attempt that PhysX cooks."""
    for attempt in range(COOK_ATTEMPTS):
        hulls = _welded_hulls(mesh, attempt)
        if not hulls:
            raise VilError(f"{what} has no piece with a volume")
        tmp = out.with_suffix(f".{os.getpid()}.tmp.ply")
        trimesh.util.concatenate(hulls).export(tmp)
        if physx_cooks(tmp):
            tmp.replace(out)
            Path(str(tmp) + ".cooks").replace(Path(str(out) + ".cooks"))
            return str(out)
        tmp.unlink()
    raise VilError(f"PhysX crashed cooking the collision hulls of {what} in {COOK_ATTEMPTS} tries (each with the "
                   f"vertices moved by up to {COOK_JITTER_M * 1e3:.2f} mm); repair or simplify the mesh")


def convex_pieces_file(mesh_path: str, cfg: PhysicsConfig) -> str:
    """The CoACD pieces of the mesh file (SAPIEN's ``do_coacd``, cached beside it as
    ``.coacd.ply``), each welded on a 0.2 mm grid and re-hulled, checked to cook in PhysX
    (``physx_cooks``), cached as ``.pieces.ply``.

    Why the weld: PhysX segfaulted cooking two of the 16 pieces CoACD made of one test mug
    (``mug_test_0008``), killing the whole process; both cooked once their vertices were snapped
    to the grid (hull volume within 1.2 %). The weld alone did not make every mesh cook
    (``mug_test_0007``), hence the check, and the jittered retries of ``_welded_hulls``."""
    from sapien.wrapper.coacd import do_coacd

    out = Path(mesh_path + ".pieces.ply")
    if mp.current_process().daemon and not Path(mesh_path + ".coacd.ply").exists():
        raise RuntimeError(f"{mesh_path} has no collision pieces yet and this pool worker cannot start CoACD's "
                           "process: call vil_app.sim.scene.prepare_collision(mesh) before starting the pool")
    coacd_file = do_coacd(mesh_path, threshold=cfg.coacd_threshold, max_convex_hull=cfg.coacd_max_hulls,
                          resolution=cfg.coacd_resolution, preprocess_resolution=cfg.coacd_preprocess_resolution,
                          mcts_iterations=cfg.coacd_mcts_iterations, mcts_max_depth=cfg.coacd_mcts_max_depth,
                          mcts_nodes=cfg.coacd_mcts_nodes, seed=0)
    if out.exists() and out.stat().st_mtime >= Path(coacd_file).stat().st_mtime and physx_cooks(out):
        return str(out)
    raw = trimesh.load(coacd_file, process=False, force="mesh")
    return _write_cooking_hulls(raw, out, f"the convex decomposition of {mesh_path}")


def convex_hull_file(mesh_path: str) -> str:
    """A file PhysX cooks into the convex hull of the mesh file: the file itself where it cooks
    (``physx_cooks``), else its welded hull (cached as ``.hull.ply``)."""
    if physx_cooks(mesh_path):
        return mesh_path
    out = Path(mesh_path + ".hull.ply")
    if out.exists() and physx_cooks(out):
        return str(out)
    hull = trimesh.load(mesh_path, process=False, force="mesh").convex_hull
    return _write_cooking_hulls(hull, out, f"the convex hull of {mesh_path}")


def add_mesh_actor(
    scene: sapien.Scene,
    mesh: trimesh.Trimesh,
    name: str,
    T_world_obj: np.ndarray,
    cfg: PhysicsConfig = PhysicsConfig(),
    kinematic: bool = False,
) -> sapien.Entity:
    """A dynamic rigid body from a watertight mesh: one convex hull if the mesh is (nearly)
    convex, CoACD pieces otherwise. Mass and inertia come from the mesh volume and
    ``cfg.object_density`` (the hulls overestimate the volume of hollow objects)."""
    material = sapien.physx.PhysxMaterial(cfg.object_static_friction, cfg.object_dynamic_friction, 0.0)
    b = scene.create_actor_builder()
    with _mesh_lock(mesh) as path:
        if is_nearly_convex(mesh, cfg.convex_tolerance):
            b.add_convex_collision_from_file(convex_hull_file(path), material=material, density=cfg.object_density)
        else:
            b.add_multiple_convex_collisions_from_file(convex_pieces_file(path, cfg), material=material,
                                                       density=cfg.object_density, decomposition="none")
        mass = max(abs(float(mesh.volume)) * cfg.object_density, 1e-3)
        com = np.asarray(mesh.center_mass, dtype=np.float64)
        inertia = np.asarray(mesh.moment_inertia, dtype=np.float64) * cfg.object_density
        evals, evecs = np.linalg.eigh(inertia)
        if np.linalg.det(evecs) < 0:
            evecs[:, 0] *= -1
        b.set_mass_and_inertia(mass, sapien.Pose(com.astype(np.float32), matrix_to_quat_wxyz(evecs).astype(np.float32)),
                               np.maximum(evals, 1e-7).astype(np.float32))
        b.set_initial_pose(pose_from_T(T_world_obj))
        if kinematic:
            b.set_physx_body_type("kinematic")
        entity = b.build(name=name)
    return entity


@contextlib.contextmanager
def _mesh_lock(mesh: trimesh.Trimesh) -> Iterator[str]:
    """The mesh's cached file, held under an exclusive file lock. The decomposition (cached beside
    the mesh file) is made under the lock too: two processes decomposing one mesh at once both
    write that cache, and both segfaulted in libsapien reading it (two executes started
    together): one process at a time per mesh."""
    path = str(cached_mesh_file(mesh))
    with open(path + ".lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        try:
            yield path
        finally:
            fcntl.flock(lock, fcntl.LOCK_UN)


def prepare_collision(mesh: trimesh.Trimesh, cfg: PhysicsConfig = PhysicsConfig()) -> None:
    """Make (or find cached) the collision pieces ``add_mesh_actor`` will load for ``mesh``.
    Call it before handing the mesh to pool workers: CoACD runs in a child process, which a
    pool's daemonic workers may not start."""
    with _mesh_lock(mesh) as path:
        if is_nearly_convex(mesh, cfg.convex_tolerance):
            convex_hull_file(path)
        else:
            convex_pieces_file(path, cfg)


def add_table(
    scene: sapien.Scene,
    centre_xy: tuple[float, float] = (0.7, 0.0),
    size: tuple[float, float, float] = (0.8, 1.2, 0.75),
    cfg: PhysicsConfig = PhysicsConfig(),
    name: str = "table",
) -> sapien.Entity:
    """A static table; ``size`` = (depth x, width y, height z); top surface at z = size[2]."""
    material = sapien.physx.PhysxMaterial(cfg.table_friction, cfg.table_friction, 0.0)
    b = scene.create_actor_builder()
    half = np.array(size) / 2.0
    b.add_box_collision(sapien.Pose([0, 0, 0]), half_size=half.tolist(), material=material)
    b.set_initial_pose(sapien.Pose([centre_xy[0], centre_xy[1], half[2]]))
    return b.build_static(name=name)


def add_ground(scene: sapien.Scene, cfg: PhysicsConfig = PhysicsConfig()) -> sapien.Entity:
    material = sapien.physx.PhysxMaterial(cfg.table_friction, cfg.table_friction, 0.0)
    b = scene.create_actor_builder()
    b.add_plane_collision(sapien.Pose(q=[0.7071068, 0, -0.7071068, 0]), material=material)
    return b.build_static(name="ground")


def rigid_body(entity: sapien.Entity) -> sapien.physx.PhysxRigidDynamicComponent:
    comp = entity.find_component_by_type(sapien.physx.PhysxRigidDynamicComponent)
    if comp is None:
        raise ValueError(f"{entity.name} has no dynamic rigid body")
    return comp
