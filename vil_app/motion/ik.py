"""Forward and inverse kinematics of the ARMAR-DE arms (+ torso) with pinocchio.

Why pinocchio: it is maintained, fast (microseconds per FK/Jacobian), reads our URDF directly and
needs no motion planner; IK is a small damped-least-squares loop on top with joint limits and
random restarts. The chain of one arm is: TorsoJoint (optional) + the 8 arm joints
(Cla1 ... Wri2); the target frame is the palm = the hand frame of docs/hand_frame.md. Poses are
in the robot's base frame (the platform, after the holonomic base joints).
"""

from __future__ import annotations


import math

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pinocchio as pin

from vil_app.errors import VilError
from vil_app.geometry.se3 import rotation_angle_deg
from vil_app.paths import robots_dir

ARM_JOINTS = ("Cla1", "Sho1", "Sho2", "Sho3", "Elb1", "Elb2", "Wri1", "Wri2")


def arm_joint_names(side: str) -> list[str]:
    S = {"left": "L", "right": "R"}[side]
    return [f"Arm{S}{i + 1}_{n}" for i, n in enumerate(ARM_JOINTS)]


@dataclass(frozen=True)
class IKConfig:
    """Damped least squares with joint limits and random restarts."""

    max_iterations: int = 150
    restarts: int = 40  # random initial configurations after the seed
    damping: float = 1e-3
    step: float = 0.8
    pos_tolerance: float = 5e-4  # m
    rot_tolerance_deg: float = 0.25
    rot_weight: float = 0.3  # metres per radian when mixing errors
    near_restarts: int = 10  # the first restarts perturb the seed (rad std below) instead of drawing anew
    near_sigma: float = 0.3
    stall_every: int = 20
    stall_ratio: float = 0.9
    """A start is given up when its error fell by less than 10 % over the last ``stall_every``
    iterations (it converges to a pose out of reach or against the joint limits)."""


@dataclass(frozen=True)
class IKResult:
    success: bool
    q: np.ndarray  # chain joint values (torso first if used)
    pos_error: float  # m
    rot_error_deg: float
    reason: str  # "ok" or "unreachable"
    iterations: int


class ArmKinematics:
    """FK/IK of one arm chain of the ARMAR-DE URDF (other joints locked at ``q_locked``)."""

    def __init__(
        self,
        side: str = "right",
        use_torso: bool = True,
        urdf: Path | None = None,
        locked: dict[str, float] | None = None,
    ) -> None:
        path = Path(urdf) if urdf is not None else robots_dir() / "armar_de" / "armar_de.urdf"
        full = pin.buildModelFromUrdf(str(path))
        self.side = side
        self.joint_names = (["TorsoJoint"] if use_torso else []) + arm_joint_names(side)
        keep = set(self.joint_names)
        q_ref = pin.neutral(full)
        locked = locked or {}
        for name, value in locked.items():
            jid = full.getJointId(name)
            q_ref[full.joints[jid].idx_q] = value
        lock_ids = [full.getJointId(full.names[i]) for i in range(1, full.njoints) if full.names[i] not in keep]
        self.model = pin.buildReducedModel(full, lock_ids, q_ref)
        self.data = self.model.createData()
        self.frame_id = self.model.getFrameId(f"{side}_palm")
        self.lower = self.model.lowerPositionLimit.copy()
        self.upper = self.model.upperPositionLimit.copy()
        names = [self.model.names[i] for i in range(1, self.model.njoints)]
        if names != self.joint_names:
            raise ValueError(f"unexpected chain order {names}")

    @property
    def dof(self) -> int:
        return self.model.nq

    def fk(self, q: np.ndarray) -> np.ndarray:
        """``T_base_palm`` for chain joint values ``q``."""
        pin.framesForwardKinematics(self.model, self.data, np.asarray(q, dtype=np.float64))
        return self.data.oMf[self.frame_id].homogeneous.copy()

    def random_q(self, rng: np.random.Generator) -> np.ndarray:
        return rng.uniform(self.lower, self.upper)

    def _solve_from(self, T_target: pin.SE3, q0: np.ndarray, cfg: IKConfig) -> tuple[np.ndarray, float, float, int]:
        # written for speed: one planning trial runs ~8000 of these solves (~1M iterations), and
        # NumPy's per-call overhead (eye, clip, solve) was most of the time
        q = np.clip(q0, self.lower, self.upper)
        w = np.array([1.0, 1.0, 1.0, cfg.rot_weight, cfg.rot_weight, cfg.rot_weight])
        reg = cfg.damping * np.eye(6)
        lower, upper = self.lower, self.upper
        model, data, fid = self.model, self.data, self.frame_id
        rot_tol = np.radians(cfg.rot_tolerance_deg)
        checkpoint = np.inf
        it = 0
        for it in range(1, cfg.max_iterations + 1):
            pin.framesForwardKinematics(model, data, q)
            cur = data.oMf[fid]
            M = cur.actInv(T_target)
            err = pin.log6(M).vector  # in the palm frame
            pos_err = math.sqrt(float(err[:3] @ err[:3]))  # (a rotation keeps the norm)
            rot_err = math.sqrt(float(err[3:] @ err[3:]))
            if pos_err < cfg.pos_tolerance and rot_err < rot_tol:
                break
            if it % cfg.stall_every == 0:  # out of reach: the error stops falling long before the limit
                score = pos_err + cfg.rot_weight * rot_err
                if score > cfg.stall_ratio * checkpoint:
                    break
                checkpoint = score
            J = pin.Jlog6(M.inverse()) @ pin.computeFrameJacobian(model, data, q, fid, pin.LOCAL)
            Jw = J * w[:, None]
            dq = Jw.T @ np.linalg.solve(Jw @ Jw.T + reg, err * w)
            q = np.minimum(np.maximum(q + cfg.step * dq, lower), upper)
        T = self.fk(q)
        pos_err = float(np.linalg.norm(T[:3, 3] - T_target.translation))
        rot_err = float(rotation_angle_deg(T[:3, :3], T_target.rotation))
        return q, pos_err, rot_err, it

    def ik(
        self,
        T_base_palm: np.ndarray,
        q_seed: np.ndarray | None = None,
        rng: np.random.Generator | None = None,
        cfg: IKConfig = IKConfig(),
        n_solutions: int = 1,
    ) -> IKResult:
        """Joint values reaching ``T_base_palm``: the seed first, then restarts (near the seed,
        then anywhere in the limits). If the
        seed start converges it wins; otherwise up to ``n_solutions`` converged restarts are
        collected and the one closest to the seed (in joint space) is returned, so consecutive
        waypoints do not jump between IK branches. If none converges, the best start is
        returned flagged ``unreachable``."""
        rng = np.random.default_rng(0) if rng is None else rng
        target = pin.SE3(np.asarray(T_base_palm, dtype=np.float64))
        starts = [np.asarray(q_seed, dtype=np.float64)] if q_seed is not None else [self.home()]
        best: tuple[float, np.ndarray, float, float, int] | None = None
        total_it = 0
        found: list[tuple[np.ndarray, float, float]] = []
        for k in range(cfg.restarts + 1):
            if k == 0:
                q0 = starts[0]
            elif k <= cfg.near_restarts:  # near the seed first: solutions on the seed's branch
                q0 = np.clip(starts[0] + rng.normal(0.0, cfg.near_sigma, self.dof), self.lower, self.upper)
            else:
                q0 = self.random_q(rng)
            q, pe, re, it = self._solve_from(target, q0, cfg)
            total_it += it
            score = pe + cfg.rot_weight * np.radians(re)
            if best is None or score < best[0]:
                best = (score, q, pe, re, total_it)
            if pe < cfg.pos_tolerance * 2 and re < cfg.rot_tolerance_deg * 2:
                if k == 0:
                    return IKResult(True, q, pe, re, "ok", total_it)
                found.append((q, pe, re))
                if len(found) >= n_solutions:
                    break
        if found:
            q, pe, re = min(found, key=lambda f: float(np.linalg.norm(f[0] - starts[0])))
            return IKResult(True, q, pe, re, "ok", total_it)
        assert best is not None
        return IKResult(False, best[1], best[2], best[3], "unreachable", total_it)

    def ik_or_raise(self, T_base_palm: np.ndarray, q_seed: np.ndarray | None = None, rng: np.random.Generator | None = None, cfg: IKConfig = IKConfig()) -> np.ndarray:
        """Like ``ik`` but raises a VilError when the pose is out of reach."""
        res = self.ik(T_base_palm, q_seed, rng, cfg)
        if not res.success:
            p = np.round(np.asarray(T_base_palm)[:3, 3], 3).tolist()
            raise VilError(
                f"the {self.side} hand cannot reach the pose at {p} (base frame): best IK error "
                f"{res.pos_error * 1000:.0f} mm / {res.rot_error_deg:.0f} deg; move the object closer "
                "to the robot or allow the torso/base to move",
                stage="ik",
            )
        return res.q

    def home(self) -> np.ndarray:
        """A comfortable arm configuration in front of the body (elbow bent, torso half down)."""
        q = np.zeros(self.dof)
        values = {"TorsoJoint": -0.2, "Sho1": 0.4, "Sho2": 0.2, "Elb1": 1.4}
        for i, n in enumerate(self.joint_names):
            short = n.split("_")[-1] if n != "TorsoJoint" else n
            if short in values:
                q[i] = values[short]
        return np.clip(q, self.lower, self.upper)


def head_look_at(
    link_poses: Callable[[dict[str, float]], dict[str, np.ndarray]],
    q: dict[str, float],
    point_world: np.ndarray,
    camera_link: str = "head_camera",
    yaw_limits: tuple[float, float] = (-1.0, 1.0),
    pitch_limits: tuple[float, float] = (-0.8, 0.8),
    iterations: int = 4,
) -> dict[str, float]:
    """Neck yaw/pitch that point the camera's optical axis (OpenCV z) at ``point_world``.

    ``link_poses(q) -> {link: T_world_link}`` is the robot's FK (e.g. ``ArmarDESim.link_poses``);
    the angles are refined a few times (the camera sits off the neck axes) and clipped to the
    limits."""
    point = np.asarray(point_world, dtype=np.float64)
    q = dict(q)
    q.setdefault("Neck_1_Yaw", 0.0)
    q.setdefault("Neck_2_Pitch", 0.0)
    for _ in range(iterations):
        T = link_poses(q)[camera_link]
        d = T[:3, :3].T @ (point - T[:3, 3])
        # camera x right = negative yaw, camera y down = positive pitch
        q["Neck_1_Yaw"] = float(np.clip(q["Neck_1_Yaw"] - np.arctan2(d[0], d[2]), *yaw_limits))
        q["Neck_2_Pitch"] = float(np.clip(q["Neck_2_Pitch"] + np.arctan2(d[1], d[2]), *pitch_limits))
    return {"Neck_1_Yaw": q["Neck_1_Yaw"], "Neck_2_Pitch": q["Neck_2_Pitch"]}
