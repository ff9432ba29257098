"""Descriptors are SO(3)-equivariant and translation-invariant by construction."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from vil_app.mimo.field import MimoField
from vil_app.mimo.model import VARIANTS, MimoNet, ModelConfig


@pytest.mark.parametrize("local_to", ["trunk", "heads"])
@pytest.mark.parametrize("variant", VARIANTS.names())
def test_descriptor_equivariance(variant: str, local_to: str) -> None:
    torch.manual_seed(0)
    field = MimoField(MimoNet(ModelConfig(variant=variant, local_to=local_to)), "box", variant)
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


@pytest.mark.parametrize("variant", VARIANTS.names())
def test_heads_mode_keeps_local_features_out_of_the_descriptor(variant: str) -> None:
    """With ``local_to="heads"`` the descriptor is a function of the latent and the query only,
    while occupancy still sees the input points near the query."""
    from vil_app.mimo.model import Code

    torch.manual_seed(0)
    net = MimoNet(ModelConfig(variant=variant, local_to="heads")).eval()
    pts = torch.randn(1, 300, 3)
    q = torch.randn(1, 50, 3)
    z = net.encode(pts).z
    other = Code(z, pts + 0.3 * torch.randn_like(pts))
    with torch.no_grad():
        d0, d1 = net.descriptor(Code(z, pts), q), net.descriptor(other, q)
        o0, o1 = net(Code(z, pts), q)["occ"], net(other, q)["occ"]
    assert d0.shape[-1] == net.descriptor_dim
    torch.testing.assert_close(d0, d1)
    assert (o0 - o1).abs().max() > 1e-4


def test_unknown_local_to_is_a_user_error() -> None:
    from vil_app.errors import VilError

    with pytest.raises(VilError, match="local_to"):
        MimoNet(ModelConfig(local_to="decoder"))
