"""``armar-de-sim``: a thin class over ``robots/armar_de/`` (URDF + README).

Joint groups, named keyframes, PD gains, the head camera mount, and the collision geometry as
meshes with forward kinematics (for Rerun and for the ray-cast head camera).
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path

import numpy as np
import trimesh
from scipy.spatial.transform import Rotation

from vil_app.errors import VilError
from vil_app.geometry.se3 import make_T
from vil_app.paths import robots_dir
from vil_app.rendering.camera import Intrinsics
from vil_app.robots.armar_de_description import FINGERS
from vil_app.robots.registry import ROBOTS

ARM = ("Cla1", "Sho1", "Sho2", "Sho3", "Elb1", "Elb2", "Wri1", "Wri2")


def _arm(S: str) -> tuple[str, ...]:
    return tuple(f"Arm{S}{i + 1}_{n}" for i, n in enumerate(ARM))


def _hand(S: str) -> tuple[str, ...]:
    return tuple(f"Hand{S}_{f.capitalize()}_{k}" for f in FINGERS for k in (1, 2, 3)) + (f"Hand{S}_Thumb_1", f"Hand{S}_Thumb_2")


@dataclass(frozen=True)
class Gains:
    stiffness: float
    damping: float
    force_limit: float


@dataclass(frozen=True)
class CameraMount:
    """The head RGB-D camera: link whose frame is the camera frame (OpenCV: x right, y down,
    z forward) and its intrinsics (Azure Kinect NFOV 2x2 binned)."""

    link: str
    intrinsics: Intrinsics


def urdf_link_meshes(path: Path) -> dict[str, trimesh.Trimesh]:
    """Collision primitives (box, cylinder, sphere) of each URDF link as one mesh in the link frame."""
    tree = ET.parse(path)
    out: dict[str, trimesh.Trimesh] = {}
    for link in tree.getroot().iter("link"):
        parts = []
        for col in link.iter("collision"):
            o = col.find("origin")
            xyz = np.array([float(v) for v in o.get("xyz", "0 0 0").split()]) if o is not None else np.zeros(3)
            rpy = np.array([float(v) for v in o.get("rpy", "0 0 0").split()]) if o is not None else np.zeros(3)
            g = col.find("geometry")
            if g is None:
                continue
            box, cyl, sph = g.find("box"), g.find("cylinder"), g.find("sphere")
            if box is not None:
                mesh = trimesh.creation.box([float(v) for v in box.get("size", "").split()])
            elif cyl is not None:
                mesh = trimesh.creation.cylinder(radius=float(cyl.get("radius", 0)), height=float(cyl.get("length", 0)), sections=16)
            elif sph is not None:
                mesh = trimesh.creation.icosphere(subdivisions=1, radius=float(sph.get("radius", 0)))
            else:
                continue
            mesh.apply_transform(make_T(Rotation.from_euler("xyz", rpy).as_matrix(), xyz))
            parts.append(mesh)
        if parts:
            out[link.get("name", "")] = trimesh.util.concatenate(parts)
    return out


@ROBOTS.register("armar-de-sim")
class ArmarDESim:
    """The simulated ARMAR-DE-like humanoid (an approximation; see robots/armar_de/README.md)."""

    name = "armar-de-sim"
    groups: dict[str, tuple[str, ...]] = {
        "base": ("BaseX", "BaseY", "BaseYaw"),
        "torso": ("TorsoJoint",),
        "head": ("Neck_1_Yaw", "Neck_2_Pitch"),
        "left_arm": _arm("L"),
        "right_arm": _arm("R"),
        "left_hand": _hand("L"),
        "right_hand": _hand("R"),
    }
    hand_actuators: dict[str, dict[str, str]] = {
        "left": {"fingers": "HandL_Middle_1", "thumb": "HandL_Thumb_1"},
        "right": {"fingers": "HandR_Middle_1", "thumb": "HandR_Thumb_1"},
    }
    palm_links = {"left": "left_palm", "right": "right_palm"}
    gains: dict[str, Gains] = {
        "base": Gains(1.0e5, 1.0e4, 1.0e6),
        "torso": Gains(1.0e5, 1.0e4, 1.0e5),
        "head": Gains(200.0, 20.0, 50.0),
        "left_arm": Gains(3000.0, 300.0, 300.0),
        "right_arm": Gains(3000.0, 300.0, 300.0),
    }
    camera = CameraMount("head_camera", Intrinsics.azure_kinect_nfov_binned())

    def __init__(self, root: Path | None = None) -> None:
        self.root = Path(root) if root is not None else robots_dir() / "armar_de"
        self.urdf_path = self.root / "armar_de.urdf"
        if not self.urdf_path.exists():
            raise VilError(f"robot description {self.urdf_path} is missing; run python -m vil_app.robots.armar_de_description")

    @property
    def keyframes(self) -> dict[str, dict[str, float]]:
        """Named configurations (joint name -> value; joints not named are 0)."""
        arm = {"Sho1": 0.35, "Sho2": 0.25, "Sho3": 0.0, "Elb1": 1.6, "Elb2": 0.0, "Wri1": 0.0, "Wri2": 0.0}
        home: dict[str, float] = {"TorsoJoint": -0.2}
        for S in ("L", "R"):
            for i, n in enumerate(ARM):
                if n in arm:
                    home[f"Arm{S}{i + 1}_{n}"] = arm[n]
        look = dict(home)
        look["Neck_2_Pitch"] = 0.65
        # looking at the table with the hands raised and drawn in (palms ~1.30 m high, 0.40 m in
        # front): from "look_at_table" the right palm hung 6 cm above a 25 cm bottle, hid its top
        # from the camera and met it on the first move
        ready = dict(look)
        for S in ("L", "R"):
            ready[f"Arm{S}{ARM.index('Sho2') + 1}_Sho2"] = 0.6
            ready[f"Arm{S}{ARM.index('Elb1') + 1}_Elb1"] = 2.2
        return {"home": home, "look_at_table": look, "ready": ready}

    def keyframe(self, name: str) -> dict[str, float]:
        kf = self.keyframes
        if name not in kf:
            raise VilError(f"unknown keyframe {name!r} of {self.name}; known: {', '.join(kf)}")
        return kf[name]

    @cached_property
    def pin_model(self):  # type: ignore[no-untyped-def]
        import pinocchio as pin

        return pin.buildModelFromUrdf(str(self.urdf_path))

    @cached_property
    def velocity_limits(self) -> dict[str, float]:
        """Joint name -> the URDF's velocity limit (rad/s, or m/s for prismatic joints)."""
        m = self.pin_model
        return {m.names[i]: float(m.velocityLimit[m.joints[i].idx_v]) for i in range(1, m.njoints)}

    def joint_names(self) -> list[str]:
        m = self.pin_model
        return [m.names[i] for i in range(1, m.njoints)]

    def q_vector(self, q: dict[str, float]) -> np.ndarray:
        """Pinocchio configuration from a name -> value mapping (others 0)."""
        import pinocchio as pin

        m = self.pin_model
        v = pin.neutral(m)
        for name, value in q.items():
            if not m.existJointName(name):
                raise VilError(f"{self.name} has no joint {name!r}")
            v[m.joints[m.getJointId(name)].idx_q] = value
        return v

    def link_poses(self, q: dict[str, float]) -> dict[str, np.ndarray]:
        """``T_world_link`` of every link for a configuration (base joints included)."""
        import pinocchio as pin

        m = self.pin_model
        d = m.createData()
        pin.framesForwardKinematics(m, d, self.q_vector(q))
        out = {}
        for f in m.frames:
            if f.type == pin.FrameType.BODY:
                out[f.name] = d.oMf[m.getFrameId(f.name)].homogeneous.copy()
        return out

    @cached_property
    def link_meshes(self) -> dict[str, trimesh.Trimesh]:
        """Collision shapes of each link as one mesh in the link frame."""
        return urdf_link_meshes(self.urdf_path)

    def world_meshes(self, q: dict[str, float], T_world_base: np.ndarray | None = None) -> dict[str, trimesh.Trimesh]:
        """Each link's collision mesh posed in the world for configuration ``q``."""
        poses = self.link_poses(q)
        Tb = np.eye(4) if T_world_base is None else np.asarray(T_world_base)
        out = {}
        for name, mesh in self.link_meshes.items():
            m = mesh.copy()
            m.apply_transform(Tb @ poses[name])
            out[name] = m
        return out
