"""Pour / place success checks on hand-built good and bad final poses (pure functions)."""

from __future__ import annotations

import numpy as np
import trimesh

from vil_app.geometry.se3 import make_T, rotvec_to_matrix
from vil_app.objects.base import ObjectInstance
from vil_app.sim.rearrange import check_place, check_pour, retreat_pose, rim_radius


def _open_cylinder(name: str, radius: float, height: float, wall: float) -> ObjectInstance:
    outer = trimesh.creation.cylinder(radius=radius, height=height, sections=48)
    outer.apply_translation([0, 0, height / 2])
    inner = trimesh.creation.cylinder(radius=radius - wall, height=height, sections=48)
    inner.apply_translation([0, 0, height / 2 + wall])
    mesh = trimesh.boolean.difference([outer, inner], engine="manifold")
    assert mesh.is_watertight
    return ObjectInstance(name, name, mesh, {})


BOWL = _open_cylinder("bowl", 0.09, 0.07, 0.005)  # wide, low container (target)
CUP = _open_cylinder("cup", 0.035, 0.09, 0.004)  # source
T_TABLE = make_T(t=[0.6, 0.0, 0.75])


def test_rim_radius() -> None:
    assert abs(rim_radius(BOWL) - 0.085) < 0.002


def _tilted_over(angle_deg: float, dx: float = 0.0, height: float = 0.05) -> np.ndarray:
    """The cup tilted about world y with its opening centre at (dx, 0, rim + height) over the bowl."""
    R = rotvec_to_matrix([0.0, np.radians(angle_deg), 0.0])
    opening = np.array([0.0, 0.0, 0.09])
    p_open = T_TABLE[:3, 3] + np.array([dx, 0.0, 0.07 + height])
    return make_T(R, p_open - R @ opening)


def test_check_pour_good_and_bad() -> None:
    good = check_pour(CUP, BOWL, _tilted_over(120.0), T_TABLE)
    assert good.success, good.reason
    assert check_pour(CUP, BOWL, _tilted_over(30.0), T_TABLE).reason == "not_tilted"
    assert check_pour(CUP, BOWL, _tilted_over(120.0, dx=0.15), T_TABLE).reason == "outside_rim"
    assert check_pour(CUP, BOWL, _tilted_over(120.0, height=0.4), T_TABLE).reason == "too_high"
    tipped = T_TABLE @ make_T(rotvec_to_matrix([np.radians(80), 0, 0]))
    assert check_pour(CUP, BOWL, _tilted_over(120.0), tipped).reason == "target_tipped_over"


def test_check_place_good_and_bad() -> None:
    floor = 0.005
    resting = T_TABLE @ make_T(t=[0.01, -0.01, floor])
    still = np.stack([resting] * 10)
    good = check_place(CUP, BOWL, resting, T_TABLE, still)
    assert good.success, (good.reason, good.metrics)
    tilted = T_TABLE @ make_T(rotvec_to_matrix([0.5, 0, 0]), [0, 0, 0.03])
    assert check_place(CUP, BOWL, tilted, T_TABLE).reason == "not_upright"
    outside = T_TABLE @ make_T(t=[0.2, 0, -0.0])
    assert check_place(CUP, BOWL, outside, T_TABLE).reason == "outside_container"
    sunk = T_TABLE @ make_T(t=[0.0, 0.0, -0.02])  # through the bowl's floor
    assert check_place(CUP, BOWL, sunk, T_TABLE).reason == "penetration"
    on_rim = T_TABLE @ make_T(t=[0.07, 0.0, floor])  # the cup's wall cuts the bowl's wall
    assert not check_place(CUP, BOWL, on_rim, T_TABLE).success
    moving = still.copy()
    moving[0, 0, 3] += 0.03
    assert check_place(CUP, BOWL, resting, T_TABLE, moving).reason == "not_at_rest"


def test_inner_footprint_of_rounded_boxes() -> None:
    """Unseen containers (rounded boxes whose long walls have vertices only at the corners): the
    opening is found on every side, and a mug set down in the middle is placed."""
    from vil_app.pipeline.trial_scene import trial_instances
    from vil_app.sim.rearrange import inner_footprint

    for i in (0, 2):
        mug, box = trial_instances("mug", "container", "test", i, ())
        fp = inner_footprint(box)
        half = box.mesh.extents[:2] / 2
        assert np.all(fp[1] > 0.8 * half - 0.02) and np.all(-fp[0] > 0.8 * half - 0.02)
        assert np.all(fp[1] < half) and np.all(-fp[0] < half)
        T_box = make_T(t=[0.6, 0.1, 0.75])
        assert check_place(mug, box, make_T(t=[0.6, 0.1, 0.762]), T_box).success
        assert not check_place(mug, box, make_T(t=[0.6 + half[0], 0.1, 0.762]), T_box).success


def test_retreat_goes_up_or_back_along_the_approach() -> None:
    # an oblique approach: the hand's z axis points down and forwards
    T = make_T(rotvec_to_matrix([0.0, np.radians(135.0), 0.0]), [0.6, 0.0, 0.9])
    up = retreat_pose(T, 0.08, "up")
    assert np.allclose(up[:3, :3], T[:3, :3]) and np.allclose(up[:3, 3] - T[:3, 3], [0.0, 0.0, 0.08])
    back = retreat_pose(T, 0.08, "approach")
    assert np.allclose(back[:3, 3] - T[:3, 3], -0.08 * T[:3, 2])
