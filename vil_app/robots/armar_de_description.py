"""The ARMAR-DE-like robot description as data, and the generator of its files.

No public model of ARMAR-DE exists. This approximates it from public ARMAR-6 facts (joint names,
limits, segment lengths; REFERENCE.md 9) with primitive collision shapes. Every dimension is in
``HAND`` / ``BODY`` below and listed in ``robots/armar_de/README.md``.

Regenerate the committed files with ``python -m vil_app.robots.armar_de_description``; it writes
``robots/armar_de/armar_de.urdf``, ``robots/armar_de_hand/armar_de_hand_{right,left}.urdf`` and
``robots/armar_de_hand/hand.yaml``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import yaml

from vil_app.io import atomic_write_text
from vil_app.paths import robots_dir
from vil_app.robots.urdf_builder import Joint, Link, Shape, write_urdf

SIDES = ("right", "left")
FINGERS = ("index", "middle", "ring", "little")


@dataclass(frozen=True)
class HandSpec:
    """Dimensions of one five-finger hand, in its hand frame (docs/hand_frame.md), right hand;
    the left hand is the mirror image in x."""

    palm_half_x: float = 0.045  # palm half width (thumb side to little-finger side)
    palm_y: tuple[float, float] = (-0.05, 0.05)  # palm from wrist edge to knuckles
    palm_thickness: float = 0.03  # palm body below the inner palm surface (z in [-t, 0])
    wrist_y: float = -0.10  # the hand mount (wrist flange) along -y
    wrist_z: float = -0.015
    finger_x: tuple[float, float, float, float] = (0.03, 0.01, -0.01, -0.03)  # index..little
    knuckle_y: float = 0.05
    finger_width: float = 0.018
    finger_thickness: float = 0.018
    # (proximal, middle, distal) lengths per finger, index..little
    finger_segments: tuple[tuple[float, float, float], ...] = (
        (0.045, 0.028, 0.022),
        (0.048, 0.030, 0.024),
        (0.045, 0.028, 0.022),
        (0.036, 0.022, 0.020),
    )
    finger_limits: tuple[float, float, float] = (1.5, 1.5, 1.0)  # closed angle per joint (rad)
    thumb_base: tuple[float, float, float] = (0.02, -0.045, -0.004)
    thumb_tilt: float = 0.4  # open thumb leans back from +z towards -y (rad)
    thumb_segments: tuple[float, float] = (0.05, 0.04)
    thumb_width: float = 0.02
    thumb_limits: tuple[float, float] = (1.2, 1.0)
    palm_mass: float = 0.45
    segment_mass: float = 0.02
    finger_stiffness: float = 6.0  # N m / rad, PD drive on each finger joint
    finger_damping: float = 0.15
    finger_force_limit: float = 1.2  # N m


HAND = HandSpec()


@dataclass(frozen=True)
class BodySpec:
    """ARMAR-6 public numbers where known (marked *), assumptions otherwise (README)."""

    base_size: tuple[float, float, float] = (0.6, 0.6, 0.3)
    base_mass: float = 80.0
    torso_z: float = 1.195  # * TorsoJoint origin height
    torso_range: tuple[float, float] = (-0.365, 0.0)  # *
    torso_size: tuple[float, float, float] = (0.22, 0.32, 0.5)
    torso_mass: float = 20.0
    shoulder_y: float = 0.09  # * Cla1 at torso +-0.09 m
    shoulder_z: float = 0.30
    clavicle_length: float = 0.16
    cla1_limit: float = 1.396  # *
    sho2_range: tuple[float, float] = (-0.24, 3.1)  # *
    elb1_range: tuple[float, float] = (0.0, 2.51)  # *
    wri1_limit: float = 0.64  # *
    wri2_limit: float = 1.52  # *
    continuous_limit: float = math.pi  # Sho1, Sho3, Elb2 are continuous on ARMAR-6
    upper_arm: float = 0.409  # *
    forearm: float = 0.364  # *
    arm_radius: float = 0.045
    upper_arm_mass: float = 2.5
    forearm_mass: float = 1.8
    neck_z: float = 0.42
    neck_yaw_limit: float = 1.0  # *
    neck_pitch_limit: float = 0.8  # *
    head_size: tuple[float, float, float] = (0.2, 0.22, 0.18)
    camera_xyz: tuple[float, float, float] = (0.1, 0.0, 0.06)  # from the neck pitch axis
    # the forearm/wrist axis runs this far behind the palm surface (hand -z), so that the wrist
    # and forearm shapes (radius <= 0.038) stay behind the palm and do not touch a grasped object
    arm_axis_below_palm: float = 0.04


BODY = BodySpec()


def _rot_cols(x: np.ndarray, y: np.ndarray, z: np.ndarray) -> np.ndarray:
    return np.column_stack([x, y, z]).astype(np.float64)


def _rpy(R: np.ndarray) -> tuple[float, float, float]:
    from scipy.spatial.transform import Rotation

    return tuple(float(v) for v in Rotation.from_matrix(R).as_euler("xyz"))  # type: ignore[return-value]


def thumb_base_rotation(h: HandSpec = HAND) -> np.ndarray:
    """Rotation of the thumb's first link frame in the hand frame: link +y along the open thumb,
    +z the thumb pad (facing the fingers), curl about link +x (= hand -x)."""
    a = h.thumb_tilt
    return _rot_cols(np.array([-1.0, 0, 0]), np.array([0, -math.sin(a), math.cos(a)]), np.array([0, math.cos(a), math.sin(a)]))


def hand_links_joints(side: str, prefix: str, root: str, h: HandSpec = HAND) -> tuple[list[Link], list[Joint]]:
    """Links (palm first) and joints of one hand; the palm link frame is the hand frame.

    Actuated joints: ``{P}Middle_1`` (all fingers) and ``{P}Thumb_1`` (thumb); every other
    finger joint mimics one of them (URDF ``<mimic>``).
    """
    m = 1.0 if side == "right" else -1.0
    P = prefix
    palm = f"{root}"
    t = h.palm_thickness
    links = [
        Link(
            palm,
            [
                Shape("box", (2 * h.palm_half_x, h.palm_y[1] - h.palm_y[0], t), (0, sum(h.palm_y) / 2, -t / 2)),
                Shape("box", (0.06, h.palm_y[0] - h.wrist_y, t), (0, (h.palm_y[0] + h.wrist_y) / 2, -t / 2)),
            ],
            h.palm_mass,
        )
    ]
    joints: list[Joint] = []
    half = h.finger_thickness / 2
    for fi, (fname, fx) in enumerate(zip(FINGERS, h.finger_x)):
        segs = h.finger_segments[fi]
        parent = palm
        for k, L in enumerate(segs):
            lname = f"{P}{fname}_{k + 1}"
            length = L if k < 2 else L - 0.002
            links.append(Link(lname, [Shape("box", (h.finger_width, length, h.finger_thickness), (0, length / 2, 0))], h.segment_mass))
            jname = f"{P}{fname.capitalize()}_{k + 1}"
            xyz = (m * fx, h.knuckle_y, -half) if k == 0 else (0.0, segs[k - 1], 0.0)
            mimic = None
            master = f"{P}Middle_1"
            if jname != master:
                mimic = (master, h.finger_limits[k] / h.finger_limits[0], 0.0)
            joints.append(Joint(jname, "revolute", parent, lname, xyz, (0, 0, 0), (1, 0, 0), 0.0, h.finger_limits[k], 2.0, 3.0, mimic))
            parent = lname
    R0 = thumb_base_rotation(h)
    parent = palm
    for k, L in enumerate(h.thumb_segments):
        lname = f"{P}thumb_{k + 1}"
        links.append(Link(lname, [Shape("box", (h.thumb_width, L, h.finger_thickness), (0, L / 2, 0))], h.segment_mass * 1.5))
        jname = f"{P}Thumb_{k + 1}"
        if k == 0:
            bx, by, bz = h.thumb_base
            xyz, rpy = (m * bx, by, bz), _rpy(R0)
        else:
            xyz, rpy = (0.0, h.thumb_segments[0], 0.0), (0.0, 0.0, 0.0)
        mimic = None if k == 0 else (f"{P}Thumb_1", h.thumb_limits[1] / h.thumb_limits[0], 0.0)
        joints.append(Joint(jname, "revolute", parent, lname, xyz, rpy, (1, 0, 0), 0.0, h.thumb_limits[k], 3.0, 3.0, mimic))
        parent = lname
    return links, joints


def hand_actuated_coupling(prefix: str, h: HandSpec = HAND) -> dict[str, tuple[str, float]]:
    """Joint name -> (actuator ``fingers``/``thumb``, closed angle at actuator value 1)."""
    out: dict[str, tuple[str, float]] = {}
    for fname in FINGERS:
        for k in range(3):
            out[f"{prefix}{fname.capitalize()}_{k + 1}"] = ("fingers", h.finger_limits[k])
    for k in range(2):
        out[f"{prefix}Thumb_{k + 1}"] = ("thumb", h.thumb_limits[k])
    return out


def hand_keypoints(side: str = "right", h: HandSpec = HAND) -> dict[str, list[float]]:
    """The fixed hand keypoints P^k in the hand frame (open hand), name -> xyz."""
    m = 1.0 if side == "right" else -1.0
    kp: dict[str, list[float]] = {"palm_centre": [0.0, 0.0, 0.0]}
    kp["wrist"] = [0.0, h.wrist_y, h.wrist_z]
    for corner, (sx, y) in {
        "palm_thumb_side_low": (1, h.palm_y[0]),
        "palm_thumb_side_high": (1, h.palm_y[1]),
        "palm_little_side_low": (-1, h.palm_y[0]),
        "palm_little_side_high": (-1, h.palm_y[1]),
    }.items():
        kp[corner] = [m * sx * h.palm_half_x, y, 0.0]
    for fi, (fname, fx) in enumerate(zip(FINGERS, h.finger_x)):
        length = sum(h.finger_segments[fi]) - 0.002
        kp[f"{fname}_base"] = [m * fx, h.knuckle_y, 0.0]
        kp[f"{fname}_middle"] = [m * fx, h.knuckle_y + h.finger_segments[fi][0] + h.finger_segments[fi][1] / 2, 0.0]
        kp[f"{fname}_tip"] = [m * fx, h.knuckle_y + length, 0.0]
    R0 = thumb_base_rotation(h)
    base = np.array([m * h.thumb_base[0], h.thumb_base[1], h.thumb_base[2]])
    d, n = R0[:, 1], R0[:, 2]
    kp["thumb_base"] = list(map(float, base + n * h.finger_thickness / 2))
    kp["thumb_middle"] = list(map(float, base + d * h.thumb_segments[0] + n * h.finger_thickness / 2))
    kp["thumb_tip"] = list(map(float, base + d * sum(h.thumb_segments) + n * h.finger_thickness / 2))
    kp["grasp_centre"] = list(GRASP_CENTRE_NOMINAL)
    return {k: [round(float(v), 5) for v in p] for k, p in kp.items()}


# Where an object of a given width (along the closing axis, +y) sits when the hand closes on it,
# right hand, with the approach pre-shape (thumb 0.35). Thin objects are pinched between the
# thumb tip and the index/middle tips; wide ones are wrapped against the palm. Measured in SAPIEN:
# the middle of the range of y offsets that succeeded when grasping cylinders of each width from
# the side with the palm 2-17 mm off the surface, and the mug-rim scan for the thin wall
# (vil_app/sim/reference_grasps.py). Objects wider than ~0.095 m collide with the open thumb.
GRASP_CENTRE_BY_WIDTH: tuple[tuple[float, float, float, float], ...] = (
    (0.005, 0.012, 0.014, 0.05),
    (0.02, 0.0, 0.01, 0.02),
    (0.04, 0.0, 0.015, 0.03),
    (0.06, 0.0, 0.02, 0.04),
    (0.08, 0.0, 0.025, 0.05),
    (0.094, 0.0, 0.03, 0.05),
)
GRASP_CENTRE_NOMINAL = (0.0, 0.015, 0.03)


def hand_yaml(h: HandSpec = HAND) -> dict:
    """The content of ``robots/armar_de_hand/hand.yaml`` (read by the grasp sampler and evaluator)."""
    return {
        "description": "ARMAR-DE-like five-finger hand (approximation, see robots/armar_de/README.md). "
        "Frame per docs/hand_frame.md: origin palm centre on the palm surface, +z approach (palm "
        "normal), +y wrist -> middle finger, x = y cross z (right hand: thumb on +x).",
        "units": "metres, radians",
        "handedness": "all values are for the right hand; the left hand is the mirror image in x "
        "(keypoints_left lists its keypoints)",
        "frame": {"origin": "palm centre on the inner palm surface", "approach_axis": [0.0, 0.0, 1.0], "finger_axis": [0.0, 1.0, 0.0]},
        "closing_axis": [0.0, 1.0, 0.0],
        "closing_note": "the thumb (at -y, near the wrist) and the four fingers (knuckles at +y) close "
        "towards each other in the y-z plane; an object is squeezed along hand y",
        "grasp_centre": list(GRASP_CENTRE_NOMINAL),
        "grasp_centre_by_width": {
            "columns": ["width", "x", "y", "z"],
            "rows": [list(r) for r in GRASP_CENTRE_BY_WIDTH],
            "note": "right hand; mirror x for the left hand; interpolate linearly in width",
        },
        "min_width": 0.004,
        "max_aperture": 0.094,
        "palm": {"size": [2 * h.palm_half_x, h.palm_y[1] - h.palm_y[0], h.palm_thickness], "centre": [0.0, sum(h.palm_y) / 2, -h.palm_thickness / 2]},
        "wrist": [0.0, h.wrist_y, h.wrist_z],
        "fingers": {
            f: {
                "base": [h.finger_x[i], h.knuckle_y, -h.finger_thickness / 2],
                "segments": list(h.finger_segments[i]),
                "length": round(sum(h.finger_segments[i]) - 0.002, 4),
                "width": h.finger_width,
                "thickness": h.finger_thickness,
                "closed_angles": list(h.finger_limits),
            }
            for i, f in enumerate(FINGERS)
        }
        | {
            "thumb": {
                "base": list(h.thumb_base),
                "open_tilt": h.thumb_tilt,
                "segments": list(h.thumb_segments),
                "length": sum(h.thumb_segments),
                "width": h.thumb_width,
                "thickness": h.finger_thickness,
                "closed_angles": list(h.thumb_limits),
            }
        },
        "preshape": {
            "fingers": 0.0,
            "thumb": 0.35,
            "note": "actuator values of the hand during the approach (grasp trials): fingers open, "
            "thumb raised towards the palm normal",
        },
        "actuators": {
            "fingers": "index/middle/ring/little, 3 joints each, joint = value * closed_angle, value in [0, 1]",
            "thumb": "2 thumb joints, joint = value * closed_angle, value in [0, 1]",
        },
        "closing_volume": {
            "note": "box in the hand frame that must contain part of the object for a grasp to close on it",
            "min": [-0.045, -0.035, 0.0],
            "max": [0.045, 0.06, 0.09],
        },
        "keypoints_note": "P^k: fixed points of the open hand (both actuators 0) in the hand frame; "
        "fingertips and finger middles on the pad side (z = 0), thumb points on its pad",
        "keypoints": hand_keypoints("right", h),
        "keypoints_left": hand_keypoints("left", h),
    }


def body_links_joints(b: BodySpec = BODY) -> tuple[list[Link], list[Joint]]:
    """The whole robot: holonomic base joints, torso, neck + camera, two arms, two hands."""
    links: list[Link] = [Link("world_root", [], 1.0)]
    joints: list[Joint] = []
    links.append(Link("base_x_link", [], 1.0))
    links.append(Link("base_y_link", [], 1.0))
    bz = b.base_size[2]
    links.append(Link("platform", [Shape("box", b.base_size, (0, 0, bz / 2)), Shape("cylinder", (0.09, b.torso_z - bz), (-0.05, 0, bz + (b.torso_z - bz) / 2))], b.base_mass))
    joints.append(Joint("BaseX", "prismatic", "world_root", "base_x_link", axis=(1, 0, 0), lower=-10, upper=10, effort=1000, velocity=1.0))
    joints.append(Joint("BaseY", "prismatic", "base_x_link", "base_y_link", axis=(0, 1, 0), lower=-10, upper=10, effort=1000, velocity=1.0))
    joints.append(Joint("BaseYaw", "revolute", "base_y_link", "platform", axis=(0, 0, 1), lower=-math.pi, upper=math.pi, effort=1000, velocity=1.0))
    tz = b.torso_size[2]
    links.append(Link("torso", [Shape("box", b.torso_size, (-0.05, 0, tz / 2 - 0.05))], b.torso_mass))
    joints.append(Joint("TorsoJoint", "prismatic", "platform", "torso", (0, 0, b.torso_z), axis=(0, 0, 1), lower=b.torso_range[0], upper=b.torso_range[1], effort=2000, velocity=0.2))
    # neck and head
    links.append(Link("neck", [Shape("cylinder", (0.04, 0.08), (0, 0, 0.04))], 0.5))
    joints.append(Joint("Neck_1_Yaw", "revolute", "torso", "neck", (0, 0, b.neck_z), axis=(0, 0, 1), lower=-b.neck_yaw_limit, upper=b.neck_yaw_limit, effort=20, velocity=2.0))
    links.append(Link("head", [Shape("box", b.head_size, (0.0, 0, 0.05))], 2.0))
    joints.append(Joint("Neck_2_Pitch", "revolute", "neck", "head", (0, 0, 0.08), axis=(0, 1, 0), lower=-b.neck_pitch_limit, upper=b.neck_pitch_limit, effort=20, velocity=2.0))
    # OpenCV camera frame: z forward (= head +x), x right (= head -y), y down (= head -z)
    R_head_cam = _rot_cols(np.array([0, -1.0, 0]), np.array([0, 0, -1.0]), np.array([1.0, 0, 0]))
    links.append(Link("head_camera", [Shape("box", (0.1, 0.04, 0.04), (0, 0, -0.02))], 0.3))
    joints.append(Joint("head_camera_joint", "fixed", "head", "head_camera", b.camera_xyz, _rpy(R_head_cam)))
    for side in SIDES:
        m = 1.0 if side == "left" else -1.0
        S = "L" if side == "left" else "R"
        A = f"Arm{S}"
        r = b.arm_radius
        links.append(Link(f"{side}_clavicle", [Shape("box", (0.1, b.clavicle_length, 0.1), (0, m * b.clavicle_length / 2, 0))], 1.5))
        joints.append(Joint(f"{A}1_Cla1", "revolute", "torso", f"{side}_clavicle", (0, m * b.shoulder_y, b.shoulder_z), axis=(0, 0, 1), lower=-b.cla1_limit, upper=b.cla1_limit, effort=150))
        links.append(Link(f"{side}_shoulder_1", [Shape("sphere", (0.06,))], 1.0))
        joints.append(Joint(f"{A}2_Sho1", "revolute", f"{side}_clavicle", f"{side}_shoulder_1", (0, m * b.clavicle_length, 0), axis=(0, -1, 0), lower=-b.continuous_limit, upper=b.continuous_limit, effort=150))
        links.append(Link(f"{side}_shoulder_2", [Shape("cylinder", (0.05, 0.1), (0, 0, -0.05))], 0.8))
        joints.append(Joint(f"{A}3_Sho2", "revolute", f"{side}_shoulder_1", f"{side}_shoulder_2", axis=(m, 0, 0), lower=b.sho2_range[0], upper=b.sho2_range[1], effort=150))
        links.append(Link(f"{side}_upper_arm", [Shape("cylinder", (r, b.upper_arm - 0.12), (0, 0, -(b.upper_arm + 0.04) / 2))], b.upper_arm_mass))
        joints.append(Joint(f"{A}4_Sho3", "revolute", f"{side}_shoulder_2", f"{side}_upper_arm", axis=(0, 0, 1), lower=-b.continuous_limit, upper=b.continuous_limit, effort=100))
        links.append(Link(f"{side}_elbow", [Shape("sphere", (0.05,))], 0.6))
        joints.append(Joint(f"{A}5_Elb1", "revolute", f"{side}_upper_arm", f"{side}_elbow", (0, 0, -b.upper_arm), axis=(0, -1, 0), lower=b.elb1_range[0], upper=b.elb1_range[1], effort=100))
        links.append(Link(f"{side}_forearm", [Shape("cylinder", (r * 0.85, b.forearm - 0.12), (0, 0, -b.forearm / 2))], b.forearm_mass))
        joints.append(Joint(f"{A}6_Elb2", "revolute", f"{side}_elbow", f"{side}_forearm", axis=(0, 0, 1), lower=-b.continuous_limit, upper=b.continuous_limit, effort=60))
        links.append(Link(f"{side}_wrist_1", [Shape("sphere", (0.035,))], 0.3))
        joints.append(Joint(f"{A}7_Wri1", "revolute", f"{side}_forearm", f"{side}_wrist_1", (0, 0, -b.forearm), axis=(1, 0, 0), lower=-b.wri1_limit, upper=b.wri1_limit, effort=30))
        links.append(Link(f"{side}_wrist_2", [Shape("cylinder", (0.03, 0.04), (0, 0, -0.02))], 0.3))
        joints.append(Joint(f"{A}8_Wri2", "revolute", f"{side}_wrist_1", f"{side}_wrist_2", axis=(0, 1, 0), lower=-b.wri2_limit, upper=b.wri2_limit, effort=30))
        # hand frame in the wrist frame (arm hanging, palm facing the body, thumb forward)
        y_h = np.array([0, 0, -1.0])
        z_h = np.array([0, -m, 0.0])
        R = _rot_cols(np.cross(y_h, z_h), y_h, z_h)
        pos = R @ (-np.array([0.0, HAND.wrist_y, -b.arm_axis_below_palm]))
        hl, hj = hand_links_joints(side, f"Hand{S}_", f"{side}_palm")
        links += hl
        joints.append(Joint(f"{side}_hand_mount", "fixed", f"{side}_wrist_2", f"{side}_palm", tuple(pos), _rpy(R)))
        joints += hj
    return links, joints


def floating_hand_links_joints(side: str) -> tuple[list[Link], list[Joint]]:
    """The hand alone on 6 virtual joints (x, y, z prismatic, then roll/pitch/yaw revolute about
    the hand's own axes) from a fixed root: a drive-controlled 6-DoF floating base."""
    links = [Link("hand_root", [], 1.0)]
    joints: list[Joint] = []
    names = ["float_x", "float_y", "float_z", "float_rx", "float_ry", "float_rz"]
    axes = [(1, 0, 0), (0, 1, 0), (0, 0, 1)] * 2
    parent = "hand_root"
    for k, (n, ax) in enumerate(zip(names, axes)):
        child = f"{n}_link"
        links.append(Link(child, [], 0.2))
        kind = "prismatic" if k < 3 else "revolute"
        lim = 1.0 if k < 3 else math.pi
        joints.append(Joint(n, kind, parent, child, axis=ax, lower=-lim, upper=lim, effort=1000, velocity=3.0))
        parent = child
    S = "R" if side == "right" else "L"
    hl, hj = hand_links_joints(side, f"Hand{S}_", "palm")
    joints.append(Joint("hand_mount", "fixed", parent, "palm"))
    return links + hl, joints + hj


def generate(out_root: Path | None = None) -> list[Path]:
    """Write the robot files; returns their paths."""
    root = robots_dir() if out_root is None else Path(out_root)
    written = []
    note = "GENERATED by python -m vil_app.robots.armar_de_description; ARMAR-DE-like approximation, see README.md"
    links, joints = body_links_joints()
    p = root / "armar_de" / "armar_de.urdf"
    p.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(p, write_urdf("armar_de", links, joints, note))
    written.append(p)
    for side in SIDES:
        links, joints = floating_hand_links_joints(side)
        p = root / "armar_de_hand" / f"armar_de_hand_{side}.urdf"
        p.parent.mkdir(parents=True, exist_ok=True)
        atomic_write_text(p, write_urdf(f"armar_de_hand_{side}", links, joints, note))
        written.append(p)
    p = root / "armar_de_hand" / "hand.yaml"
    atomic_write_text(p, "# GENERATED by python -m vil_app.robots.armar_de_description\n" + yaml.safe_dump(hand_yaml(), sort_keys=False, default_flow_style=None, width=100))
    written.append(p)
    return written


if __name__ == "__main__":
    for path in generate():
        print(path)
