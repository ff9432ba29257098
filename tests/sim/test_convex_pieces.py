"""Convex decomposition of object meshes for PhysX: welded pieces, cached, and a mesh whose raw
CoACD pieces crashed PhysX's cooking builds and rests on the table."""

from __future__ import annotations

import numpy as np
import trimesh

from vil_app.objects import get_category
from vil_app.sim.scene import WELD_GRID_M, PhysicsConfig, cached_mesh_file, convex_pieces_file
from vil_app.sim.robot_sim import RobotSceneConfig, RobotSim


def test_mug_whose_raw_pieces_crashed_physx_builds_and_rests() -> None:
    mug = get_category("mug").sample("test", 8)  # two of its 16 raw CoACD pieces segfaulted PhysX
    path = str(cached_mesh_file(mug.mesh))
    pieces_file = convex_pieces_file(path, PhysicsConfig())
    assert convex_pieces_file(path, PhysicsConfig()) == pieces_file  # cached
    pieces = trimesh.load(pieces_file, process=False, force="mesh").split(only_watertight=False)
    assert 1 < len(pieces) <= PhysicsConfig().coacd_max_hulls
    for p in pieces:  # every vertex on the weld grid, every piece convex
        v = np.asarray(p.vertices) / WELD_GRID_M
        assert np.allclose(v, np.round(v), atol=1e-6)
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
