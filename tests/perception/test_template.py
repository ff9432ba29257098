"""The canonical container fitted to a rendered, noisy view of unseen containers on a table:
footprint, height, yaw (up to the box's half turn) and frame origin recovered."""

from __future__ import annotations

import numpy as np
import pytest

from vil_app.geometry.se3 import make_T, rotvec_to_matrix
from vil_app.mimo.dataset import render_partial_cloud
from vil_app.objects import get_category
from vil_app.perception.template import fit_upright_template

TABLE_Z = 0.75


@pytest.mark.parametrize("index,yaw", [(3, 0.7), (5, -1.2)])
def test_container_fit_from_one_view(index: int, yaw: float) -> None:
    cat = get_category("container")
    canon = cat.canonical().mesh.sample(3000, seed=index)
    inst = cat.sample("test", index)
    T = make_T(rotvec_to_matrix([0.0, 0.0, yaw]), [0.6, 0.1, TABLE_Z])
    # the head camera's side: above and in front of the table
    seen = render_partial_cloud(inst.mesh, T, np.array([-0.7, 0.1, 0.9]), 1.0, 320, True, np.random.default_rng(index))
    seen = seen[seen[:, 2] > TABLE_Z + 0.012]  # the table band is not the object (as segmentation does)
    fit = fit_upright_template(np.asarray(canon), seen, np.array([0.0, 0.0, 1.0]), -TABLE_Z)
    world = inst.mesh.copy().apply_transform(T)
    assert np.allclose(fit.points.min(axis=0), world.bounds[0], atol=0.012)
    assert np.allclose(fit.points.max(axis=0), world.bounds[1], atol=0.012)
    assert np.linalg.norm(fit.T_world_frame[:3, 3] - T[:3, 3]) < 0.012
    assert np.allclose(fit.T_world_frame[:3, 2], [0.0, 0.0, 1.0])
    fitted_yaw = np.arctan2(fit.T_world_frame[1, 0], fit.T_world_frame[0, 0])
    d = (fitted_yaw - yaw + np.pi / 2) % np.pi - np.pi / 2  # a box is the same turned by 180 deg
    assert abs(np.degrees(d)) < 5.0
    assert fit.residual < 0.008
    # the affine map carries the canonical mesh onto the fitted shape
    placed = cat.canonical().mesh.copy().apply_transform(fit.A_world_canon)
    assert np.allclose(placed.bounds, world.bounds, atol=0.015)
