"""Descriptors are SO(3)-equivariant and translation-invariant by construction."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from vil_app.mimo.field import MimoField
from vil_app.mimo.model import VARIANTS, MimoNet, ModelConfig


@pytest.mark.parametrize("variant", VARIANTS.names())
def test_descriptor_equivariance(variant: str) -> None:
    torch.manual_seed(0)
    field = MimoField(MimoNet(ModelConfig(variant=variant)), "box", variant)
    rng = np.random.default_rng(0)
    pts = rng.normal(size=(400, 3)) * np.array([0.05, 0.03, 0.08])
    q = rng.normal(size=(200, 3)) * 0.06
    from scipy.spatial.transform import Rotation

    R = Rotation.random(random_state=2).as_matrix()
    t = np.array([0.4, -0.2, 0.9])
    d0 = field.point_descriptors(field.encode(pts), q)
    d1 = field.point_descriptors(field.encode(pts @ R.T + t), q @ R.T + t)
    rel = np.linalg.norm(d1 - d0) / np.linalg.norm(d0)
    assert rel < 1e-4
    np.testing.assert_allclose(np.linalg.norm(d0, axis=1), 1.0, atol=1e-5)
    # and the descriptor does depend on the query (not a constant)
    assert np.linalg.norm(d0[0] - d0[1]) > 1e-3
    # pose descriptor: rotating the pose with the cloud leaves it unchanged
    T = np.eye(4)
    T[:3, 3] = [0.02, 0.0, 0.05]
    X = rng.normal(size=(50, 3)) * 0.02
    TR = np.eye(4)
    TR[:3, :3], TR[:3, 3] = R, t
    p0 = field.pose_descriptor(field.encode(pts), T[None], X)
    p1 = field.pose_descriptor(field.encode(pts @ R.T + t), (TR @ T)[None], X)
    assert np.linalg.norm(p1 - p0) / np.linalg.norm(p0) < 1e-4
