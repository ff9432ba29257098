"""Object-frame transfer on novel instances with the shipped MIMO weights: one noisy partial view
of an upright test mug, completed by MIMO, the canonical mug's frame placed on it."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh
from scipy.spatial.transform import Rotation

from vil_app.geometry.se3 import make_T, rotation_angle_deg
from vil_app.grasping.inference import TransferConfig, transfer_object_frame
from vil_app.mimo.dataset import render_partial_cloud
from vil_app.mimo.field import complete_cloud, load_mimo
from vil_app.mimo.transfer import RegistrationConfig, ViewEvidence
from vil_app.objects import get_category

VIEW = np.array([-0.7, 0.1, 0.65])  # from the object towards a head-height camera
DIST = 0.8


def _errors(registered: bool) -> tuple[list[float], list[float]]:
    field = load_mimo("mug")
    cat = get_category("mug")
    canon = np.asarray(trimesh.sample.sample_surface(cat.canonical().mesh, 1500, seed=0)[0])
    rot, up = [], []
    for i in range(3):
        rng = np.random.default_rng([11, i])
        inst = cat.sample("test", i)
        T = make_T(Rotation.from_euler("z", rng.uniform(0, 2 * np.pi)).as_matrix(), [0.55, -0.1, 0.8])
        partial = render_partial_cloud(inst.mesh, T, VIEW, DIST, 320, True, rng)
        centre = T[:3, :3] @ inst.mesh.bounds.mean(axis=0) + T[:3, 3]
        camera = centre + DIST * VIEW / np.linalg.norm(VIEW)
        cloud = complete_cloud(field, partial, seed=i)
        cfg = TransferConfig(seed=i, registration=RegistrationConfig(enabled=registered))
        Tc = transfer_object_frame(field, canon, cloud, cfg, ViewEvidence(partial, camera)).T
        rot.append(rotation_angle_deg(Tc[:3, :3], T[:3, :3]))
        up.append(float(np.degrees(np.arccos(np.clip(Tc[:3, 2] @ T[:3, 2], -1.0, 1.0)))))
    return rot, up


@pytest.mark.slow
def test_registered_frame_is_upright_and_beats_descriptors_alone() -> None:
    rot, up = _errors(True)
    rot_d, _ = _errors(False)
    assert np.median(up) < 15.0, up
    assert np.median(rot) < 30.0, rot
    assert np.median(rot) < np.median(rot_d), (rot, rot_d)
