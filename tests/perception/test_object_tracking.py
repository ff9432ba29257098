"""Object tracking when the hand hides what it carries: free-space evidence (the camera sees the
table where the object stood) moves the object with the hand. Rendered with our ray caster,
seen from straight above, a box-shaped 'hand' covering a cup while it lifts and carries it."""

from __future__ import annotations

import dataclasses

import numpy as np
import trimesh

from vil_app.geometry.se3 import apply_T, make_T
from vil_app.perception.hand import FrameObservation, HandFrame
from vil_app.perception.hand_fit import HandState
from vil_app.perception.objects import GeometricSegmenter, ObjectsConfig, _seen_through_share
from vil_app.perception.scene import estimate_table, pointmap_world
from vil_app.rendering.camera import Intrinsics, look_at
from vil_app.rendering.raycast import Renderer, SceneObject

K = Intrinsics(width=160, height=144, fx=150.0, fy=150.0, cx=79.5, cy=71.5)
T_WC = look_at(np.array([0.02, -0.06, 0.9]), np.array([0.02, 0.0, 0.0]), np.array([0.0, 1.0, 0.0]))
TABLE = trimesh.creation.box([1.0, 1.0, 0.02], make_T(t=[0.0, 0.0, -0.01]))
CUP = trimesh.creation.cylinder(radius=0.035, height=0.08, transform=make_T(t=[0.0, 0.0, 0.04]))
BLOCK = trimesh.creation.box([0.14, 0.12, 0.06], make_T(t=[0.0, 0.0, 0.03]))
HAND = trimesh.creation.box([0.11, 0.11, 0.03])
CUP_START = np.array([-0.1, 0.0, 0.0])
HAND_ABOVE = np.array([0.0, 0.0, 0.082 + 0.015])


def _trajectory() -> list[tuple[np.ndarray, np.ndarray]]:
    """(cup position, hand position) per frame: the hand comes down onto the cup, holds still,
    then lifts it and carries it 18 cm to the side and 10 cm up."""
    frames = []
    for s in np.linspace(0.0, 1.0, 6):
        frames.append((CUP_START, CUP_START + HAND_ABOVE + (1.0 - s) * np.array([0.0, -0.3, 0.15])))
    frames += [(CUP_START, CUP_START + HAND_ABOVE)] * 3
    for s in np.linspace(0.0, 1.0, 12)[1:]:
        cup = CUP_START + s * np.array([0.18, 0.02, 0.10])
        frames.append((cup, cup + HAND_ABOVE))
    return frames


def _render_and_track(cfg: ObjectsConfig) -> tuple[np.ndarray, np.ndarray]:
    """Track the scene; returns the cup track's final position and the true one."""
    renderer = Renderer()
    seg = GeometricSegmenter(cfg)
    table = None
    hand_corners = np.array([[x, y, z] for x in (-0.055, 0.055) for y in (-0.055, 0.055) for z in (-0.015, 0.015)])
    traj = _trajectory()
    for i, (cup, hand) in enumerate(traj):
        objs = [SceneObject("table", TABLE, np.eye(4), instance_id=1),
                SceneObject("cup", CUP, make_T(t=cup), color=(200, 60, 60), instance_id=2),
                SceneObject("block", BLOCK, make_T(t=[0.15, 0.12, 0.0]), color=(60, 60, 200), instance_id=3),
                SceneObject("hand", HAND, make_T(t=hand), color=(220, 170, 140), instance_id=4)]
        fr = renderer.render(objs, K, T_WC)
        depth = fr.depth.astype(np.float64)
        pw = pointmap_world(depth, K, T_WC)
        if table is None:
            table = estimate_table(pw.reshape(-1, 3)[np.isfinite(pw.reshape(-1, 3)[:, 0])])
        state = HandState(T_world_wrist=make_T(t=hand), joints=np.zeros(1), forearm_angles=np.zeros(2),
                          keypoints=hand_corners + hand)
        hf = HandFrame(state=state, mask=fr.seg == 4, confidence=1.0, n_pixels=int((fr.seg == 4).sum()))
        seg.step(FrameObservation(i, fr.rgb, depth, pw, K, T_WC, table), hf)
    tracks = seg.finish()
    model_c = [t.model_points.mean(0) for t in tracks]
    cup_track = min(range(len(tracks)), key=lambda k: np.linalg.norm(model_c[k][:2] - CUP_START[:2]))
    t = tracks[cup_track]
    end = apply_T(t.T_world_obj[-1], model_c[cup_track][None])[0]
    start = model_c[cup_track]
    return end - start, traj[-1][0] - CUP_START


def test_seen_through_share_is_free_space_evidence() -> None:
    renderer = Renderer()
    at = make_T(t=CUP_START)
    cup = SceneObject("cup", CUP, at, instance_id=2)
    table = SceneObject("table", TABLE, np.eye(4), instance_id=1)
    seen = renderer.render([table, cup], K, T_WC)
    model = apply_T(np.linalg.inv(at), pointmap_world(seen.depth, K, T_WC)[seen.seg == 2])  # what the camera saw of it
    hand_over_place = SceneObject("hand", HAND, make_T(t=CUP_START + HAND_ABOVE), instance_id=4)

    def share(objs: list[SceneObject]) -> float:
        fr = renderer.render(objs, K, T_WC)
        obs = FrameObservation(0, fr.rgb, fr.depth.astype(np.float64), pointmap_world(fr.depth, K, T_WC), K, T_WC, None)
        return _seen_through_share(apply_T(at, model), obs, 0.01)

    assert share([table, cup]) < 0.02  # the cup is where the model says
    assert share([table]) > 0.9  # gone: the table is seen through the model
    assert share([table, hand_over_place]) < 0.02  # hidden by the hand: no evidence either way


def test_a_cup_hidden_by_the_hand_while_carried_moves_with_it() -> None:
    moved, truth = _render_and_track(ObjectsConfig())
    assert np.linalg.norm(moved - truth) < 0.015, (moved, truth)
    # without the free-space rule the hidden cup is left where it stood (what the rule fixes)
    stayed, _ = _render_and_track(dataclasses.replace(ObjectsConfig(), vacated_share=2.0))
    assert np.linalg.norm(stayed) < 0.02, stayed
