"""Synthetic human demonstrations: a hand + forearm grasps a source object with a task-specific
grasp and pours it into / places it in a target object, rendered as an RGB-D video.

World frame: z up, the table top is the plane z = 0; the person stands at -x, facing +x, and the
camera (their head) looks down at the table from about 1 m. The demonstrating hand is the right
hand (world -y is its side of the table).

The motion is a sequence of minimum-jerk segments of the palm pose and the finger joints: rest ->
reach (pre-shape) -> approach -> close (fingers stop at contact, checked by the signed distance of
the finger capsules) -> lift -> transport -> pour (tilt, hold) or place (lower, open, retreat).
While grasped the object is rigidly attached to the palm (``T_world_obj = T_world_palm @
inv(T_obj_palm)``).
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np
import trimesh
from scipy.spatial.transform import Rotation, Slerp

from vil_app.demo.format import CameraSpec, TaskSpec, write_camera, write_frame, write_task
from vil_app.demo.ground_truth import GroundTruth, GTObject, write_ground_truth
from vil_app.errors import VilError
from vil_app.geometry.se3 import invert_T, make_T
from vil_app.io import atomic_dir, atomic_save_npz
from vil_app.objects import human_hand as hh
from vil_app.objects.base import ObjectInstance
from vil_app.registry import Registry
from vil_app.rendering.camera import Intrinsics, look_at

GraspKind = Literal["rim", "handle", "neck", "body"]
UP = np.array([0.0, 0.0, 1.0])


@dataclass(frozen=True)
class SynthTask:
    """One of the paper's grasp-framework tasks (T7-T10)."""

    name: str
    kind: Literal["pour", "place"]
    source_category: str
    target_category: str
    grasp: GraspKind
    description: str


TASKS: Registry[SynthTask] = Registry("synthetic demo task")
for _t in (
    SynthTask("place_mug", "place", "mug", "container", "rim", "grasp a mug at its rim from the top, place it upright in a container"),
    SynthTask("pour_mug", "pour", "mug", "bowl", "handle", "grasp a mug at its handle from the side, pour into a bowl"),
    SynthTask("place_bottle", "place", "bottle", "container", "neck", "grasp a bottle at its neck, place it upright in a container"),
    SynthTask("pour_bottle", "pour", "bottle", "bowl", "body", "grasp a bottle at its body, pour into a bowl"),
):
    TASKS.add(_t.name, _t)

RESOLUTIONS: dict[str, Callable[[], Intrinsics]] = {
    "320x288": Intrinsics.azure_kinect_nfov_binned,
    "640x576": Intrinsics.azure_kinect_nfov,
}


def resolve_intrinsics(resolution: str) -> Intrinsics:
    """Intrinsics for ``WxH``: the Azure Kinect NFOV presets, or any size with their 10:9 aspect
    (the binned preset scaled, e.g. ``160x144`` for fast tests)."""
    if resolution in RESOLUTIONS:
        return RESOLUTIONS[resolution]()
    try:
        w, h = (int(v) for v in resolution.lower().split("x"))
    except ValueError:
        w = h = 0
    if w <= 0 or h <= 0 or w * 288 != h * 320:
        raise VilError(f"resolution {resolution!r} must be WxH with the NFOV aspect 10:9 "
                       f"(e.g. {', '.join(RESOLUTIONS)}, 160x144)")
    return Intrinsics.azure_kinect_nfov_binned().scaled(w / 320.0)


@dataclass(frozen=True)
class SynthConfig:
    """Settings of ``vil-app synth-demo`` (defaults give a bundled-demo-like recording)."""

    task: str = "pour_mug"
    seed: int = 0
    resolution: str = "320x288"
    """``320x288`` (Azure Kinect NFOV 2x2 binned) or ``640x576`` (NFOV unbinned)."""
    split: str = "train"
    """Object split the source and target instances are drawn from (train, test, ood)."""
    fps: float = 15.0
    speed: float = 1.0
    """Scales every segment duration by 1/speed (2.0 = half as long)."""
    depth_noise: bool = True
    rgb_format: Literal["jpg", "png"] = "jpg"
    jpeg_quality: int = 90
    depth_scale: float = 1000.0
    rrd: bool = True
    """Also write ``synth_demo.rrd`` (Rerun recording) into the demo directory."""
    command: str = ""
    """The command line recorded in task.yaml as ``generated_by``."""


# ----------------------------------------------------------------------------------------------
# Geometry helpers


class MeshShape:
    """Signed distance and ray casts against one mesh in its own frame (Open3D)."""

    def __init__(self, mesh: trimesh.Trimesh) -> None:
        import open3d as o3d

        self.mesh = mesh
        self.scene = o3d.t.geometry.RaycastingScene()
        self.scene.add_triangles(
            o3d.core.Tensor(np.asarray(mesh.vertices, dtype=np.float32)),
            o3d.core.Tensor(np.asarray(mesh.faces, dtype=np.uint32)),
        )
        self._o3d = o3d

    def sdf(self, points: np.ndarray) -> np.ndarray:
        p = np.asarray(points, dtype=np.float32).reshape(-1, 3)
        d = self.scene.compute_signed_distance(self._o3d.core.Tensor(p)).numpy()
        return d.reshape(np.shape(points)[:-1])

    def cast(self, origin: np.ndarray, direction: np.ndarray) -> float:
        r = np.concatenate([origin, direction]).astype(np.float32)[None]
        t = float(self.scene.cast_rays(self._o3d.core.Tensor(r))["t_hit"].numpy()[0])
        return t


def _min_jerk(t: np.ndarray) -> np.ndarray:
    t = np.clip(t, 0.0, 1.0)
    return 10 * t**3 - 15 * t**4 + 6 * t**5


def _interp_pose(A: np.ndarray, B: np.ndarray, s: np.ndarray) -> np.ndarray:
    rots = Rotation.from_matrix(np.stack([A[:3, :3], B[:3, :3]]))
    R = Slerp([0.0, 1.0], rots)(s).as_matrix()
    out = np.repeat(np.eye(4)[None], len(s), axis=0)
    out[:, :3, :3] = R
    out[:, :3, 3] = A[:3, 3] + s[:, None] * (B[:3, 3] - A[:3, 3])
    return out


def _frame_xz(x: np.ndarray, z: np.ndarray, origin: np.ndarray) -> np.ndarray:
    """Pose with axes x, z (z exact, x orthogonalised), y = z x x."""
    z = z / np.linalg.norm(z)
    x = x - np.dot(x, z) * z
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    return make_T(np.stack([x, y, z], axis=1), origin)


def _rot_z(a: float) -> np.ndarray:
    return Rotation.from_euler("z", a).as_matrix()


def _azimuth_dir(a: float) -> np.ndarray:
    return np.array([np.cos(a), np.sin(a), 0.0])


# ----------------------------------------------------------------------------------------------
# Task-specific grasps, in the source object's canonical frame


def _side_grasp(axis_point: np.ndarray, radius: float, u: np.ndarray, bar_offset: float) -> np.ndarray:
    """``T_obj_palm`` of a side power grasp around a vertical cylinder (axis through
    ``axis_point``, ``radius``), the hand on the ``u`` side (horizontal unit), thumb up; the
    cylinder lies across the palm under the knuckles, ``bar_offset`` along the palm's x (up)."""
    z = -u
    x = UP.copy()
    y = np.cross(z, x)
    R = np.stack([x, y, z], axis=1)
    # the cylinder sits under the proximal phalanges: 4 cm towards the fingers from the palm centre
    origin = axis_point + u * (radius + 0.004) - y * 0.040 - x * bar_offset
    return make_T(R, origin)


def grasp_in_object(
    task: SynthTask, obj: ObjectInstance, shape: MeshShape, rng: np.random.Generator
) -> tuple[np.ndarray, str, float]:
    """A task-specific palm pose in the object's frame, the grasp type (``power``/``pinch``) and
    the azimuth (object frame, rad) of the hand side, used to orient the object on the table."""
    kp = obj.keypoints
    if task.grasp == "rim":
        # top rim grasp, on the rim away from the handle (+x is the handle)
        phi = np.pi + rng.uniform(-0.6, 0.6)
        r_rim = float(np.linalg.norm(kp["rim_opposite_handle"][:2]))
        z_rim = float(kp["rim_opposite_handle"][2])
        radial = _azimuth_dir(phi)
        y = radial
        z = -UP
        x = np.cross(y, z)
        origin = radial * (r_rim - 0.046) + UP * (z_rim + 0.022)
        return make_T(np.stack([x, y, z], axis=1), origin), "pinch", phi
    if task.grasp == "handle":
        u = np.array([1.0, 0.0, 0.0])  # the handle points to +x
        hc = kp["handle_centre"]
        # find the handle bar along -x at the handle centre's height: outer and inner surface
        start = hc + u * 0.03
        t_out = shape.cast(start, -u)
        t_in = shape.cast(start - u * (t_out + 0.001), -u) + t_out + 0.001
        if not (np.isfinite(t_in) and t_in - t_out < 0.04):
            raise VilError(f"{obj.name}: could not find the handle bar at handle_centre; is the handle along +x?")
        bar_r = 0.5 * (t_in - t_out)
        bar_c = start - u * 0.5 * (t_in + t_out)
        return _side_grasp(bar_c, bar_r, u, -0.012), "power", 0.0
    if task.grasp in ("neck", "body"):
        key = "neck_centre" if task.grasp == "neck" else "body_side"
        p = kp[key]
        r = float(np.linalg.norm(p[:2]))
        h = float(p[2]) + (rng.uniform(-0.004, 0.004) if task.grasp == "neck" else rng.uniform(-0.01, 0.015))
        phi = rng.uniform(-np.pi, np.pi)
        u = _azimuth_dir(phi)
        return _side_grasp(np.array([0.0, 0.0, h]), r, u, -0.012 if task.grasp == "neck" else 0.0), "power", phi
    raise VilError(f"unknown grasp kind {task.grasp!r}")


def _joint_of_finger() -> np.ndarray:
    out = np.zeros(hh.N_JOINTS, dtype=int)
    for f, idx in enumerate(hh.FINGER_JOINTS):
        out[list(idx)] = f
    return out


def close_fingers(
    T_obj_wrist: np.ndarray,
    q_open: np.ndarray,
    q_closed: np.ndarray,
    shape: MeshShape,
    side: hh.HandSide = "right",
    steps: int = 24,
    refine: int = 8,
    margin: float = 0.0005,
) -> np.ndarray:
    """Close every finger from ``q_open`` towards ``q_closed`` until its capsules touch the object
    (signed distance of a capsule axis point <= its radius + ``margin``), searched on a coarse
    grid then refined; a finger whose proximal phalanx touches keeps curling its distal joints.
    Returns the joint vector."""
    radii = hh.segment_radii()
    seg_finger = hh.finger_of_segment()
    joint_finger = _joint_of_finger()

    def search(q_from: np.ndarray, delta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Largest closing fraction per finger without contact, and the segment that touches."""
        lo, hi = np.zeros(5), np.ones(5)
        seg_at = np.full(5, -1)
        for it, n in enumerate((steps, refine)):
            grid = lo[None, :] + np.linspace(0.0, 1.0, n + 1)[:, None] * (hi - lo)[None, :]  # (C, 5)
            Q = q_from[None] + grid[:, joint_finger] * delta[None]
            pts, _ = hh.capsule_samples(np.repeat(T_obj_wrist[None], len(grid), axis=0), Q, side)
            hit = ((shape.sdf(pts) - radii[None, :, None]) <= margin).any(axis=2)  # (C, 15)
            new_lo, new_hi = lo.copy(), hi.copy()
            for f in range(5):
                rows = np.nonzero(hit[:, seg_finger == f].any(axis=1))[0]
                if len(rows) == 0:
                    new_lo[f] = new_hi[f] = hi[f] if it else 1.0
                    continue
                k = max(rows[0] - 1, 0)
                new_lo[f], new_hi[f] = grid[k, f], grid[min(k + 1, len(grid) - 1), f]
                if it == 0:
                    seg_at[f] = int(np.nonzero(hit[rows[0], seg_finger == f])[0][0])
            lo, hi = new_lo, new_hi
        return lo, seg_at

    delta = q_closed - q_open
    c, seg_at = search(q_open, delta)
    q = q_open + c[joint_finger] * delta
    # fingers stopped on their proximal phalanx keep curling the two distal joints
    distal = np.zeros(hh.N_JOINTS)
    for f, idx in enumerate(hh.FINGER_JOINTS):
        if seg_at[f] == 0:
            distal[list(idx[2:])] = 1.0
    if distal.any():
        delta2 = (q_closed - q) * distal
        c2, _ = search(q, delta2)
        q = q + c2[joint_finger] * delta2
    return q


def open_until_clear(
    T_obj_wrist: np.ndarray, q_pre: np.ndarray, shape: MeshShape, side: hh.HandSide = "right", clearance: float = 0.003
) -> np.ndarray:
    """Open each finger of the pre-shape towards the flat hand until it is ``clearance`` away from
    the object at the grasp pose (so the approach does not pass through the object)."""
    q = q_pre.copy()
    flat = np.zeros(hh.N_JOINTS)
    flat[1] = hh.JOINT_LOWER[1]  # the thumb swings out of the palm plane, away from the object
    c = np.linspace(0.0, 1.0, 21)
    Q = q_pre[None] + c[:, None] * (flat - q_pre)[None]
    pts, radii = hh.capsule_samples(np.repeat(T_obj_wrist[None], len(c), axis=0), Q, side, per_segment=6)
    d = (shape.sdf(pts) - radii[None, :, None]).min(axis=2)  # (C, 15)
    seg_finger = hh.finger_of_segment()
    for f, idx in enumerate(hh.FINGER_JOINTS):
        ok = np.nonzero((d[:, seg_finger == f] > clearance).all(axis=1))[0]
        k = int(ok[0]) if len(ok) else len(c) - 1
        q[list(idx)] = Q[k, list(idx)]
    return q


def _palm_points(T_obj_palm: np.ndarray) -> np.ndarray:
    T_obj_wrist = T_obj_palm @ invert_T(hh.T_wrist_palm())
    v = np.asarray(hh.hand_mesh(np.eye(4), np.zeros(hh.N_JOINTS), with_forearm=False).vertices)
    return v @ T_obj_wrist[:3, :3].T + T_obj_wrist[:3, 3]


def clear_palm(T_obj_palm: np.ndarray, shape: MeshShape, T_world_obj: np.ndarray, clearance: float = 0.0015,
               table_clearance: float = 0.006) -> np.ndarray:
    """Slide a side grasp up along the palm's x axis (<= 4 cm) until the flat hand's palm clears
    the object by ``clearance`` and the hand stays ``table_clearance`` above the table; if no
    slide is enough, also back the palm off along its approach axis."""
    T = np.asarray(T_obj_palm, dtype=np.float64)
    palm_idx = None
    for back in np.arange(0.0, 0.0201, 0.004):
        for up in np.arange(0.0, 0.0401, 0.004):
            Tc = T.copy()
            Tc[:3, 3] += T[:3, 0] * up - T[:3, 2] * back
            pts = _palm_points(Tc)
            if palm_idx is None:
                # palm hull only: vertices behind the finger bases (wrist-frame y < 0.09)
                local = pts @ Tc[:3, :3] - Tc[:3, 3] @ Tc[:3, :3]
                palm_idx = local[:, 1] < 0.09 - 0.044
            z_world = pts @ T_world_obj[:3, :3].T[:, 2] + T_world_obj[2, 3]
            if shape.sdf(pts[palm_idx]).min() > clearance and z_world.min() > table_clearance:
                return Tc
    return Tc


def finger_penetration(T_obj_wrist: np.ndarray, q: np.ndarray, shape: MeshShape, side: hh.HandSide = "right") -> float:
    """Deepest penetration (m, >= 0) of the finger capsules into the object."""
    pts, radii = hh.capsule_samples(T_obj_wrist, q, side, per_segment=8)
    d = shape.sdf(pts) - radii[:, None]
    return float(max(0.0, -d.min()))


# ----------------------------------------------------------------------------------------------
# Scene layout


@dataclass(frozen=True, eq=False)
class SceneLayout:
    T_world_cam: np.ndarray
    T_world_source: np.ndarray
    T_world_target: np.ndarray
    shoulder: np.ndarray


def _footprint_radius(obj: ObjectInstance) -> float:
    return float(np.linalg.norm(np.asarray(obj.mesh.vertices)[:, :2], axis=1).max())


def _arm_elbow(shoulder: np.ndarray, wrist: np.ndarray, upper: float = 0.30, fore: float = 0.27) -> np.ndarray:
    """Elbow position of a two-link arm from shoulder to wrist, elbow hanging down and out."""
    d = wrist - shoulder
    L = float(np.linalg.norm(d))
    n = d / L
    L = min(L, upper + fore - 1e-4)
    a = (upper**2 - fore**2 + L**2) / (2 * L)
    h = np.sqrt(max(upper**2 - a**2, 0.0))
    # swivel direction: down and to the right of the arm line
    down = np.array([0.0, -0.45, -1.0])
    v = down - np.dot(down, n) * n
    v /= np.linalg.norm(v)
    return shoulder + n * a + v * h


# ----------------------------------------------------------------------------------------------
# Generation


@dataclass(frozen=True, eq=False)
class SynthResult:
    """What ``generate_demo`` made: the demo path, its ground truth and a few quality figures."""

    path: Path
    ground_truth: GroundTruth
    n_frames: int
    max_finger_penetration_m: float
    min_hand_table_clearance_m: float
    seconds: float

    def summary(self) -> list[tuple[str, str]]:
        """Rows describing the generated demo, for the terminal."""
        gt = self.ground_truth
        return [
            ("source", gt.source.name),
            ("target", gt.target.name),
            ("grasp", f"{gt.grasp_type} at frame {gt.t_grasp}, task reached at frame {gt.t_release}"),
            ("finger penetration", f"{self.max_finger_penetration_m * 1000:.1f} mm (max)"),
            ("time", f"{self.seconds:.1f} s"),
        ]


def _sample_objects(task: SynthTask, split: str, rng: np.random.Generator) -> tuple[ObjectInstance, ObjectInstance, int, int]:
    from vil_app.objects import get_category

    i_s = int(rng.integers(0, 1000))
    i_t = int(rng.integers(0, 1000))
    src = get_category(task.source_category).sample(split, i_s)
    tgt = get_category(task.target_category).sample(split, i_t)
    return src, tgt, i_s, i_t


def _gt_object(role: str, obj: ObjectInstance, index: int) -> GTObject:
    return GTObject(role=role, category=obj.category, name=obj.name, split=obj.split, index=index, seed=obj.seed,
                    params=dict(obj.params), keypoints=dict(obj.keypoints), mesh=obj.mesh)


def _table_meshes() -> tuple[trimesh.Trimesh, trimesh.Trimesh]:
    table = trimesh.creation.box(extents=[1.2, 1.6, 0.04])
    table.apply_translation([0.15, 0.0, -0.02])
    floor = trimesh.creation.box(extents=[5.0, 5.0, 0.02])
    floor.apply_translation([0.0, 0.0, -0.76])
    return table, floor


@dataclass(frozen=True, eq=False)
class DemoPlan:
    """The planned demonstration (before rendering): scene, per-frame hand and object poses."""

    task: SynthTask
    source: ObjectInstance
    target: ObjectInstance
    source_index: int
    target_index: int
    T_world_cam: np.ndarray
    T_world_palm: np.ndarray
    T_world_wrist: np.ndarray
    joints: np.ndarray
    keypoints: np.ndarray
    T_world_source: np.ndarray
    T_world_target: np.ndarray
    t_grasp: int
    t_release: int
    T_obj_palm: np.ndarray
    grasp_type: str
    forearm_dirs: np.ndarray
    finger_penetration_m: float

    @property
    def n_frames(self) -> int:
        return len(self.T_world_palm)


def plan_demo(cfg: SynthConfig) -> DemoPlan:
    """Plan the whole demonstration (no rendering): scene, per-frame hand and object poses."""
    task = TASKS.get(cfg.task)
    rng = np.random.default_rng([cfg.seed, 7231])
    src, tgt, i_s, i_t = _sample_objects(task, cfg.split, rng)
    s_src, s_tgt = MeshShape(src.mesh), MeshShape(tgt.mesh)

    T_obj_palm, grasp_type, phi_hand = grasp_in_object(task, src, s_src, rng)

    # where the hand comes from (world azimuth of the object->hand direction)
    if task.grasp == "rim":
        # fingers point away from the person (+x world) +- 35 deg
        world_hand_az = rng.uniform(-0.6, 0.6)
    else:
        world_hand_az = np.radians(rng.uniform(-125.0, -75.0))
    # yaw the source so the grasp side (object azimuth phi_hand) faces that way in the world
    yaw_src = world_hand_az - phi_hand
    r_src, r_tgt = _footprint_radius(src), _footprint_radius(tgt)
    for _ in range(200):
        ps = np.array([rng.uniform(-0.04, 0.14), rng.uniform(-0.24, -0.08), 0.0])
        pt = np.array([rng.uniform(0.0, 0.16), rng.uniform(0.04, 0.20), 0.0])
        if np.linalg.norm(ps[:2] - pt[:2]) > r_src + r_tgt + 0.05:
            break
    else:
        raise VilError("could not place the source and target objects apart; try another seed")
    yaw_tgt = rng.uniform(-np.pi, np.pi)
    T_world_src0 = make_T(_rot_z(yaw_src), ps)
    T_world_tgt = make_T(_rot_z(yaw_tgt), pt)

    # camera: head ~1 m from the table centre, looking down 45-60 deg
    look = np.array([0.05, -0.02, 0.04]) + rng.uniform(-0.03, 0.03, 3) * [1, 1, 0.3]
    dist = rng.uniform(0.92, 1.08)
    elev = np.radians(rng.uniform(45.0, 60.0))
    az = np.radians(rng.uniform(-10.0, 10.0))
    eye = look + dist * np.array([-np.cos(elev) * np.cos(az), -np.cos(elev) * np.sin(az), np.sin(elev)])
    T_world_cam = look_at(eye, look)
    shoulder = eye + np.array([0.12, -0.19, -0.28])

    # --- key poses of the palm (world) -------------------------------------------------------
    T_world_palm_grasp = T_world_src0 @ T_obj_palm
    T_wrist_palm = hh.T_wrist_palm()
    T_palm_wrist = invert_T(T_wrist_palm)
    q_pre = hh.preshape(grasp_type, diameter=0.03)
    q_closed = hh.closed_shape(grasp_type)
    T_obj_wrist = T_obj_palm @ T_palm_wrist

    # side grasps: slide the hand up along the palm x (vertical) until the palm clears the object
    # (e.g. a bottle's shoulder below its neck) and the hand clears the table
    if task.grasp != "rim":
        T_obj_palm = clear_palm(T_obj_palm, s_src, T_world_src0)
        T_world_palm_grasp = T_world_src0 @ T_obj_palm
        T_obj_wrist = T_obj_palm @ T_palm_wrist

    q_pre = open_until_clear(T_obj_wrist, q_pre, s_src)
    q_grasp = close_fingers(T_obj_wrist, q_pre, q_closed, s_src)
    penetration = finger_penetration(T_obj_wrist, q_grasp, s_src)

    approach = T_world_palm_grasp[:3, 2]
    T_pre = T_world_palm_grasp.copy()
    T_pre[:3, 3] = T_pre[:3, 3] - approach * rng.uniform(0.07, 0.10) + UP * 0.03
    # resting hand near the body: fingers forward and a little down, palm facing left-down
    y_rest = np.array([0.85, 0.25, -0.25]) + rng.uniform(-0.1, 0.1, 3)
    z_rest = np.array([0.0, 0.6, -0.8])
    x_rest = np.cross(y_rest, z_rest)
    T_rest = _frame_xz(x_rest, z_rest, np.array([-0.30, -0.28, 0.16]) + rng.uniform(-0.03, 0.03, 3))
    q_rest = hh.clip_joints(hh.preshape("open") + np.array([0, 0, 0, 0] + [0.25, 0, 0.3, 0.2] * 4)
                            + rng.uniform(-0.08, 0.08, hh.N_JOINTS))

    T_lift_obj = T_world_src0.copy()
    T_lift_obj[:3, 3] += UP * rng.uniform(0.10, 0.13)

    tgt_top = float(max(v[2] for v in tgt.keypoints.values()))
    frames_pose: list[np.ndarray] = []
    frames_q: list[np.ndarray] = []
    attached: list[bool] = []

    def dur(base: float) -> int:
        return max(2, round(base * rng.uniform(0.88, 1.12) / cfg.speed * cfg.fps))

    # task key poses of the *object*
    if task.kind == "place":
        inner = tgt.keypoints["floor_centre"]
        hx = float(tgt.keypoints["rim_px"][0]) - 0.012 - r_src
        hy = float(tgt.keypoints["rim_py"][1]) - 0.012 - r_src
        off = np.array([rng.uniform(-1, 1) * max(hx, 0.0) * 0.4, rng.uniform(-1, 1) * max(hy, 0.0) * 0.4, 0.0])
        p_place = T_world_tgt[:3, :3] @ (inner + off) + T_world_tgt[:3, 3]
        yaw_place = yaw_src + rng.uniform(-0.3, 0.3)
        T_obj_place = make_T(_rot_z(yaw_place), p_place + UP * 0.001)
        T_obj_above = T_obj_place.copy()
        T_obj_above[:3, 3] = p_place + UP * max(0.06, tgt_top - p_place[2] + 0.04)
        task_keys = [T_obj_above, T_obj_place]
    else:
        # pour: tilt about the palm's finger axis so the opening goes down beyond the palm side
        tilt = np.radians(rng.uniform(110.0, 130.0))
        R_lift_palm = (T_lift_obj @ T_obj_palm)[:3, :3]
        axis = R_lift_palm[:, 1]
        axis = axis - np.dot(axis, UP) * UP
        axis /= np.linalg.norm(axis)
        R_tilts = [Rotation.from_rotvec(sgn * tilt * axis).as_matrix() for sgn in (1.0, -1.0)]
        lip_dir = R_lift_palm[:, 2]
        R_tilt = max(R_tilts, key=lambda R: float(np.dot(R @ UP, lip_dir)))
        R_pour = R_tilt @ T_lift_obj[:3, :3]
        if task.source_category == "mug":
            opening = np.array([0.0, 0.0, float(src.keypoints["rim_opposite_handle"][2])])
        else:
            opening = np.asarray(src.keypoints["cap_top"], dtype=np.float64)
        bowl_rim_z = float(tgt.keypoints["rim_px"][2])
        bowl_r = float(np.linalg.norm(tgt.keypoints["rim_px"][:2]))
        target_xy = T_world_tgt[:3, 3] + _azimuth_dir(rng.uniform(-np.pi, np.pi)) * rng.uniform(0.0, 0.3) * bowl_r
        p_open = np.array([target_xy[0], target_xy[1], bowl_rim_z + rng.uniform(0.025, 0.045)])
        T_obj_pour = make_T(R_pour, p_open - R_pour @ opening)
        # raise until the source clears the bowl by 1 cm and stays above the table
        verts = np.asarray(src.mesh.vertices)
        T_tgt_world = invert_T(T_world_tgt)
        for _ in range(40):
            vw = verts @ T_obj_pour[:3, :3].T + T_obj_pour[:3, 3]
            if s_tgt.sdf(vw @ T_tgt_world[:3, :3].T + T_tgt_world[:3, 3]).min() > 0.01 and vw[:, 2].min() > 0.01:
                break
            T_obj_pour[:3, 3] += UP * 0.005
        T_obj_prepour = T_obj_pour.copy()
        R_half = Rotation.from_rotvec(Rotation.from_matrix(R_tilt).as_rotvec() * 0.25).as_matrix()
        T_obj_prepour[:3, :3] = R_half @ T_lift_obj[:3, :3]
        T_obj_prepour[:3, 3] = T_obj_pour[:3, 3] + UP * 0.03 - lip_dir * 0.05
        task_keys = [T_obj_prepour, T_obj_pour]

    palm_of = lambda T_obj: T_obj @ T_obj_palm

    def segment(T_a: np.ndarray, T_b: np.ndarray, q_a: np.ndarray, q_b: np.ndarray, n: int, att: bool,
                arc: float = 0.0) -> None:
        """Minimum-jerk move; ``arc`` (m) bows the path upwards (and a little sideways) mid-way."""
        s = _min_jerk(np.arange(1, n + 1) / n)
        poses = _interp_pose(T_a, T_b, s)
        if arc:
            side = np.cross(UP, T_b[:3, 3] - T_a[:3, 3])
            side = side / max(np.linalg.norm(side), 1e-9)
            bow = UP + side * rng.uniform(-0.3, 0.3)
            poses[:, :3, 3] += np.sin(np.pi * s)[:, None] * arc * bow
        for k in range(n):
            frames_pose.append(poses[k])
            frames_q.append(q_a + s[k] * (q_b - q_a))
            attached.append(att)

    # rest hold
    for _ in range(dur(0.25)):
        frames_pose.append(T_rest)
        frames_q.append(q_rest)
        attached.append(False)
    segment(T_rest, T_pre, q_rest, q_pre, dur(1.0), False, arc=rng.uniform(0.02, 0.06))
    segment(T_pre, T_world_palm_grasp, q_pre, q_pre, dur(0.5), False)
    segment(T_world_palm_grasp, T_world_palm_grasp, q_pre, q_grasp, dur(0.3), False)
    t_grasp = len(frames_pose) - 1  # fingers closed on the object; it moves with the palm from here
    attached[t_grasp] = True
    segment(T_world_palm_grasp, palm_of(T_lift_obj), q_grasp, q_grasp, dur(0.5), True)
    segment(palm_of(T_lift_obj), palm_of(task_keys[0]), q_grasp, q_grasp, dur(1.0), True, arc=rng.uniform(0.01, 0.04))
    if task.kind == "place":
        segment(palm_of(task_keys[0]), palm_of(task_keys[1]), q_grasp, q_grasp, dur(0.6), True)
        t_release = len(frames_pose) - 1
        T_placed = palm_of(task_keys[1])
        segment(T_placed, T_placed, q_grasp, q_pre, dur(0.25), False)
        T_away = T_placed.copy()
        T_away[:3, 3] += -T_placed[:3, 2] * 0.08 + UP * 0.08
        segment(T_placed, T_away, q_pre, hh.preshape("open"), dur(0.6), False, arc=rng.uniform(0.0, 0.03))
    else:
        segment(palm_of(task_keys[0]), palm_of(task_keys[1]), q_grasp, q_grasp, dur(0.8), True)
        t_release = len(frames_pose) - 1
        T_hold = palm_of(task_keys[1])
        for _ in range(dur(0.5)):
            frames_pose.append(T_hold)
            frames_q.append(q_grasp)
            attached.append(True)

    n = len(frames_pose)
    T_world_palm = np.stack(frames_pose)
    joints = np.stack(frames_q)
    T_world_wrist = T_world_palm @ T_palm_wrist
    T_world_source = np.empty((n, 4, 4))
    T_palm_obj = invert_T(T_obj_palm)
    current = T_world_src0
    for i in range(n):
        if attached[i] or (task.kind == "pour" and i >= t_grasp):
            current = T_world_palm[i] @ T_palm_obj
        T_world_source[i] = current
    T_world_target = np.repeat(T_world_tgt[None], n, axis=0)
    keypoints = hh.forward_kinematics(T_world_wrist, joints)
    elbows = np.stack([_arm_elbow(shoulder, T_world_wrist[i, :3, 3]) for i in range(n)])
    forearm_dirs = elbows - T_world_wrist[:, :3, 3]
    forearm_dirs /= np.linalg.norm(forearm_dirs, axis=1, keepdims=True)

    return DemoPlan(
        task=task, source=src, target=tgt, source_index=i_s, target_index=i_t, T_world_cam=T_world_cam,
        T_world_palm=T_world_palm, T_world_wrist=T_world_wrist, joints=joints, keypoints=keypoints,
        T_world_source=T_world_source, T_world_target=T_world_target, t_grasp=int(t_grasp),
        t_release=int(t_release), T_obj_palm=T_obj_palm, grasp_type=grasp_type, forearm_dirs=forearm_dirs,
        finger_penetration_m=penetration,
    )


def _render_frames(cfg: SynthConfig, plan: DemoPlan, K: Intrinsics) -> Iterator[tuple[int, Any, trimesh.Trimesh, tuple]]:
    """Yield (index, RGBDFrame, hand mesh) for every frame of the plan."""
    from vil_app.rendering.noise import DepthNoise
    from vil_app.rendering.raycast import Renderer, SceneObject
    from vil_app.rendering.textures import CheckerTexture, WoodTexture

    rng_tex = np.random.default_rng([cfg.seed, 99])
    table, floor = _table_meshes()
    palette_src = [(200, 60, 50), (40, 90, 170), (235, 235, 225), (60, 140, 80), (230, 180, 40), (120, 70, 150)]
    palette_tgt = [(230, 230, 230), (70, 130, 190), (210, 120, 60), (90, 90, 95), (180, 200, 90), (150, 40, 60)]
    c_src = palette_src[int(rng_tex.integers(len(palette_src)))]
    c_tgt = palette_tgt[int(rng_tex.integers(len(palette_tgt)))]
    wood = WoodTexture(phase=float(rng_tex.uniform(0, 6.28)))
    floor_tex = CheckerTexture(square_m=0.4, color_a=(110, 110, 115), color_b=(95, 95, 100))
    renderer = Renderer()
    noise = DepthNoise() if cfg.depth_noise else None
    rng_noise = np.random.default_rng([cfg.seed, 4242])
    skin = tuple(int(np.clip(c + d, 0, 255)) for c, d in zip(hh.SKIN_RGB, rng_tex.integers(-20, 20, 3)))
    for i in range(plan.n_frames):
        hand = hh.hand_mesh(plan.T_world_wrist[i], plan.joints[i], forearm_dir_world=plan.forearm_dirs[i])
        objs = [
            SceneObject("table", table, np.eye(4), texture=wood, instance_id=1),
            SceneObject("floor", floor, np.eye(4), texture=floor_tex, instance_id=5),
            SceneObject("source", plan.source.mesh, plan.T_world_source[i], color=c_src, instance_id=2),
            SceneObject("target", plan.target.mesh, plan.T_world_target[i], color=c_tgt, instance_id=3),
            SceneObject("hand", hand, np.eye(4), color=skin, instance_id=4),
        ]
        fr = renderer.render(objs, K, plan.T_world_cam, noise=noise, rng=rng_noise if noise else None, with_normals=False)
        yield i, fr, hand, (c_src, c_tgt, skin)


def generate_demo(cfg: SynthConfig, out: Path, progress: bool = False) -> SynthResult:
    """Plan, render and write a synthetic demo directory at ``out`` (atomically)."""
    import time

    t0 = time.perf_counter()
    K = resolve_intrinsics(cfg.resolution)
    plan = plan_demo(cfg)
    task = plan.task
    out = Path(out)
    n = plan.n_frames
    with atomic_dir(out) as tmp:
        spec = TaskSpec(task=task.name, kind=task.kind, source_category=task.source_category,
                        target_category=task.target_category, fps=float(cfg.fps), hand="right",
                        description=task.description + " (synthetic)", generated_by=cfg.command)
        write_task(tmp, spec)
        write_camera(tmp, CameraSpec.from_intrinsics(K, cfg.depth_scale, plan.T_world_cam))
        rec = None
        if cfg.rrd:
            from vil_app.viz.blueprint import send_blueprint
            from vil_app.viz.core import open_recording

            rec = open_recording("vil-app synth-demo", tmp / "synth_demo.rrd")
            send_blueprint(rec, "demo")
        segs = np.zeros((n, K.height, K.width), dtype=np.uint8)
        it = _render_frames(cfg, plan, K)
        if progress:
            from tqdm import tqdm

            it = tqdm(it, total=n, desc=f"rendering {task.name}", unit="frame")
        colors = None
        for i, fr, hand, colors in it:
            write_frame(tmp, i, fr.rgb, fr.depth, cfg.depth_scale, rgb_format=cfg.rgb_format, jpeg_quality=cfg.jpeg_quality)
            segs[i] = fr.seg.astype(np.uint8)
            if rec is not None:
                _log_frame(rec, i, fr, hand, plan, K, colors, cfg)
        gt = GroundTruth(
            side="right", grasp_type=plan.grasp_type, T_world_wrist=plan.T_world_wrist,
            T_world_palm=plan.T_world_palm, joints=plan.joints, keypoints_world=plan.keypoints,
            T_world_source=plan.T_world_source, T_world_target=plan.T_world_target,
            t_grasp=plan.t_grasp, t_release=plan.t_release, T_obj_palm=plan.T_obj_palm,
            source=_gt_object("source", plan.source, plan.source_index), target=_gt_object("target", plan.target, plan.target_index),
        )
        write_ground_truth(tmp, gt)
        atomic_save_npz(tmp / "ground_truth" / "seg.npz", seg=segs,
                        instance_ids=np.array([1, 2, 3, 4, 5]), instance_names=np.array(["table", "source", "target", "hand", "floor"]))
        if rec is not None:
            from vil_app.viz.core import close_recording

            close_recording(rec)
    clearance = float((plan.keypoints[..., 2]).min())
    return SynthResult(path=out, ground_truth=gt, n_frames=n, max_finger_penetration_m=plan.finger_penetration_m,
                       min_hand_table_clearance_m=clearance, seconds=time.perf_counter() - t0)


def _log_frame(rec: Any, i: int, fr: Any, hand: trimesh.Trimesh, plan: DemoPlan, K: Intrinsics, colors: tuple, cfg: SynthConfig) -> None:
    from vil_app.viz.core import TIMELINE_FRAME, log_mesh, log_pose
    from vil_app.viz.hand import log_hand_skeleton
    from vil_app.viz.rgbd import log_rgbd

    c_src, c_tgt, skin = colors
    if i == 0:
        table, _ = _table_meshes()
        log_mesh(rec, "demo/table", table, color=(170, 130, 90))
        log_mesh(rec, "demo/objects/source/mesh", plan.source.mesh, color=c_src)
        log_mesh(rec, "demo/objects/target/mesh", plan.target.mesh, color=c_tgt)
    rec.set_time(TIMELINE_FRAME, sequence=i)
    log_rgbd(rec, "demo/camera", fr, K, plan.T_world_cam, jpeg_quality=85, depth_scale=cfg.depth_scale)
    log_hand_skeleton(rec, "demo/hand", plan.keypoints[i])
    log_mesh(rec, "demo/hand/mesh", hand, color=skin, static=False)
    log_pose(rec, "demo/objects/source", plan.T_world_source[i])
    log_pose(rec, "demo/objects/target", plan.T_world_target[i])
