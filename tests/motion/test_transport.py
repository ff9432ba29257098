"""The carried source is raised over the target where it is above it, and only there."""

from __future__ import annotations

import numpy as np
import trimesh

from vil_app.geometry.se3 import make_T
from vil_app.motion.approach import densify
from vil_app.motion.transport import TransportClearance


def _open_box(rng: np.random.Generator, height: float) -> np.ndarray:
    """Points on the walls and floor of an open 20 x 20 cm box standing on z = 0 at (0.6, 0)."""
    box = trimesh.creation.box([0.2, 0.2, height], make_T(t=[0.6, 0.0, height / 2]))
    pts = box.sample(4000, seed=int(rng.integers(1 << 31)))
    return pts[pts[:, 2] < height - 1e-6]  # no lid


def test_source_crosses_the_rim_above_it() -> None:
    rng = np.random.default_rng(0)
    target = _open_box(rng, 0.12)
    source = trimesh.creation.cylinder(0.04, 0.1).sample(800, seed=1) + [0.3, 0.0, 0.05]  # on the table
    T_grasp = make_T(t=[0.3, 0.0, 0.12])
    clear = TransportClearance(T_grasp, source, target, clearance=0.02, margin=0.04)
    # a low straight path from beside the box to a pose that holds the source inside it
    T_goal = make_T(t=[0.6, 0.0, 0.08])
    path = densify(make_T(t=[0.3, 0.0, 0.2]), [T_goal], 0.01)
    raised = [clear.raised(P) for P in path]
    top = target[:, 2].max()
    for P, Q in zip(path, raised):
        assert np.allclose(P[:3, :3], Q[:3, :3]) and np.allclose(P[:2, 3], Q[:2, 3])  # only straight up
        pts = clear.carried(Q)
        d = np.min(np.linalg.norm(pts[:, None, :2] - target[None, ::20, :2], axis=2), axis=1)
        over = d < 0.04
        if over.any():  # over the box, the source's bottom is above its rim
            assert pts[over, 2].min() >= top + 0.02 - 1e-9
        assert clear.raise_needed(Q) < 1e-9
    # the unraised path's goal holds the source below the rim; raised, it is right above the goal
    assert clear.carried(T_goal)[:, 2].min() < top
    assert raised[-1][2, 3] > T_goal[2, 3] + 0.05
    # far from the box nothing changes
    T_far = make_T(t=[0.0, 0.5, 0.13])
    assert clear.raise_needed(T_far) == 0.0 and np.allclose(clear.raised(T_far), T_far)


def test_no_target_points_no_raise() -> None:
    clear = TransportClearance(np.eye(4), np.zeros((5, 3)), np.zeros((0, 3)))
    assert clear.raise_needed(make_T(t=[0.0, 0.0, -1.0])) == 0.0
