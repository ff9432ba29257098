"""Convex decomposition of object meshes for PhysX: welded pieces, cached, checked to cook in a
child process; meshes whose pieces crashed PhysX's cooking build and rest on the table."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import trimesh

from vil_app.objects import get_category
from vil_app.sim import scene as scene_mod
from vil_app.sim.scene import COOK_JITTER_M, WELD_GRID_M, PhysicsConfig, cached_mesh_file, convex_pieces_file
from vil_app.sim.robot_sim import RobotSceneConfig, RobotSim


def test_mug_whose_raw_pieces_crashed_physx_builds_and_rests() -> None:
    mug = get_category("mug").sample("test", 8)  # two of its 16 raw CoACD pieces segfaulted PhysX
    path = str(cached_mesh_file(mug.mesh))
    pieces_file = convex_pieces_file(path, PhysicsConfig())
    assert convex_pieces_file(path, PhysicsConfig()) == pieces_file  # cached
    pieces = trimesh.load(pieces_file, process=False, force="mesh").split(only_watertight=False)
    assert 1 < len(pieces) <= PhysicsConfig().coacd_max_hulls
    for p in pieces:  # every vertex on the weld grid (or moved off it by a retry's jitter), every piece convex
        v = np.asarray(p.vertices) / WELD_GRID_M
        assert np.allclose(v, np.round(v), atol=COOK_JITTER_M / WELD_GRID_M + 1e-6)
        assert abs(p.convex_hull.volume - p.volume) < 1e-3 * p.volume + 1e-12
    # together the pieces cover the mug's volume roughly (hulls of a hollow object: more)
    assert sum(p.volume for p in pieces) > 0.8 * mug.mesh.volume
    sim = RobotSim(RobotSceneConfig(seed=0))
    T = np.eye(4)
    T[:3, 3] = [0.6, 0.0, sim.table_top - float(mug.mesh.bounds[0][2]) + 0.002]
    sim.add_object(mug, T, "source")
    sim.settle(0.5)
    assert abs(sim.object_pose("source")[2, 3] - T[2, 3]) < 0.01  # it stands on the table


def _build_in_worker(mesh: trimesh.Trimesh) -> str:
    """Runs in a pool worker (daemonic: it may not start CoACD's process)."""
    from vil_app.sim.scene import add_mesh_actor, make_scene

    scene = make_scene()
    try:
        add_mesh_actor(scene, mesh, "ring", np.eye(4))
    except RuntimeError as e:
        return f"error: {e}"
    return "built"


def test_pool_workers_build_a_mesh_once_its_pieces_are_prepared(tmp_path, monkeypatch) -> None:
    import multiprocessing as mp

    from vil_app.sim.scene import prepare_collision

    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))  # a fresh machine: nothing decomposed yet
    ring = trimesh.creation.annulus(r_min=0.02, r_max=0.03, height=0.04)  # not convex: CoACD pieces
    assert str(cached_mesh_file(ring)).startswith(str(tmp_path))
    with mp.get_context("spawn").Pool(1) as pool:
        before = pool.apply(_build_in_worker, (ring,))
        prepare_collision(ring)
        after = pool.apply(_build_in_worker, (ring,))
    assert before.startswith("error:") and "prepare_collision" in before
    assert after == "built"


def test_mug_whose_welded_pieces_crashed_physx_builds_and_rests() -> None:
    # 4 of its 15 welded CoACD pieces segfaulted PhysX's cooking (an 8-trial execute died in
    # trial 7 on the AMD machine); the cooking check in a child process retries them
    mug = get_category("mug").sample("test", 7)
    pieces_file = convex_pieces_file(str(cached_mesh_file(mug.mesh)), PhysicsConfig())
    assert scene_mod.physx_cooks(pieces_file)  # verdict cached beside the file
    assert Path(pieces_file + ".cooks").exists()
    sim = RobotSim(RobotSceneConfig(seed=0))
    T = np.eye(4)
    T[:3, 3] = [0.6, 0.0, sim.table_top - float(mug.mesh.bounds[0][2]) + 0.002]
    sim.add_object(mug, T, "source")
    sim.settle(0.5)
    assert abs(sim.object_pose("source")[2, 3] - T[2, 3]) < 0.01


# stands in for PhysX crashing on some hulls: the child segfaults on a file whose vertices all
# lie on the weld grid, and really loads (with SAPIEN) any other
_CRASH_ON_GRID = (
    "import os, signal, sys, warnings\n"
    "import numpy as np, trimesh\n"
    "v = np.asarray(trimesh.load(sys.argv[1], process=False, force='mesh').vertices) / %r\n"
    "if np.allclose(v, np.round(v), atol=1e-6): os.kill(os.getpid(), signal.SIGSEGV)\n"
    "warnings.simplefilter('ignore')\n"
    "import sapien\n"
    "sapien.physx.PhysxCollisionShapeConvexMesh.load_multiple(filename=sys.argv[1], scale=[1.0, 1.0, 1.0], "
    "material=sapien.physx.PhysxMaterial(0.5, 0.5, 0.0))\n"
) % WELD_GRID_M


def test_a_hull_file_that_crashes_the_cooking_process_is_retried_with_moved_vertices(tmp_path, monkeypatch) -> None:
    from vil_app.errors import VilError

    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    monkeypatch.setattr(scene_mod, "_COOK_CHECK", _CRASH_ON_GRID)
    box = trimesh.creation.box(extents=(0.04, 0.03, 0.02))  # convex: cooked as one hull
    path = str(cached_mesh_file(box))
    assert not scene_mod.physx_cooks(path)  # the child crashed, this process did not
    hull_file = scene_mod.convex_hull_file(path)
    assert hull_file.endswith(".hull.ply") and scene_mod.physx_cooks(hull_file)
    v = np.asarray(trimesh.load(hull_file, process=False, force="mesh").vertices)
    off_grid = np.abs(v / WELD_GRID_M - np.round(v / WELD_GRID_M)) * WELD_GRID_M
    assert 0 < off_grid.max() <= COOK_JITTER_M and len(v) == 8
    scene = scene_mod.make_scene()
    actor = scene_mod.add_mesh_actor(scene, box, "box", np.eye(4))  # builds from the retried hull
    assert actor.name == "box"
    # a load that fails without crashing is a clear error, not a retry
    monkeypatch.setattr(scene_mod, "_COOK_CHECK", "raise SystemExit('no hull here')")
    with pytest.raises(VilError, match="no hull here"):
        scene_mod.physx_cooks(str(tmp_path / "other.ply"))
