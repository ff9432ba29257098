"""A tiny URDF writer for robots built from primitive shapes (boxes, cylinders, spheres).

Inertials are computed from each link's collision primitives and a mass, so every link has a
valid, non-zero inertia tensor. No ``<visual>`` tags are written: SAPIEN needs Vulkan for them,
and the viewer draws the collision shapes instead.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from xml.sax.saxutils import quoteattr

import numpy as np
from scipy.spatial.transform import Rotation


@dataclass(frozen=True)
class Shape:
    """A collision primitive in its link's frame. ``kind``: box (size = full extents), cylinder
    (size = (radius, length), axis = local z, as in URDF) or sphere (size = (radius,))."""

    kind: str
    size: tuple[float, ...]
    xyz: tuple[float, float, float] = (0.0, 0.0, 0.0)
    rpy: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def volume(self) -> float:
        if self.kind == "box":
            return float(np.prod(self.size))
        if self.kind == "cylinder":
            return float(np.pi * self.size[0] ** 2 * self.size[1])
        if self.kind == "sphere":
            return float(4.0 / 3.0 * np.pi * self.size[0] ** 3)
        raise ValueError(self.kind)

    def local_inertia(self, m: float) -> np.ndarray:
        """Inertia about the shape's own centre, in the shape frame."""
        if self.kind == "box":
            x, y, z = self.size
            return m / 12.0 * np.diag([y * y + z * z, x * x + z * z, x * x + y * y])
        if self.kind == "cylinder":
            r, h = self.size
            a = m * (3 * r * r + h * h) / 12.0
            return np.diag([a, a, 0.5 * m * r * r])
        r = self.size[0]
        return np.eye(3) * 0.4 * m * r * r

    def rotation(self) -> np.ndarray:
        return Rotation.from_euler("xyz", self.rpy).as_matrix()


@dataclass
class Link:
    name: str
    shapes: list[Shape] = field(default_factory=list)
    mass: float = 0.1

    def inertial(self) -> tuple[np.ndarray, np.ndarray]:
        """(centre of mass, inertia about it in the link frame), mass split by shape volume."""
        if not self.shapes:
            # a frame link without shapes gets the inertia of a 5 cm sphere (virtual joints need
            # inertia comparable to the links they carry to stay numerically stable)
            r = 0.05
            return np.zeros(3), np.eye(3) * 0.4 * self.mass * r * r
        vols = np.array([s.volume() for s in self.shapes])
        ms = self.mass * vols / vols.sum()
        centres = np.array([s.xyz for s in self.shapes], dtype=np.float64)
        com = (ms[:, None] * centres).sum(0) / self.mass
        inertia = np.zeros((3, 3))
        for s, m, c in zip(self.shapes, ms, centres):
            R = s.rotation()
            d = c - com
            inertia += R @ s.local_inertia(m) @ R.T + m * (np.dot(d, d) * np.eye(3) - np.outer(d, d))
        # keep the tensor strictly positive definite for PhysX
        inertia += np.eye(3) * 1e-7
        return com, inertia


@dataclass
class Joint:
    name: str
    kind: str  # revolute, prismatic, fixed
    parent: str
    child: str
    xyz: tuple[float, float, float] = (0.0, 0.0, 0.0)
    rpy: tuple[float, float, float] = (0.0, 0.0, 0.0)
    axis: tuple[float, float, float] = (0.0, 0.0, 1.0)
    lower: float = 0.0
    upper: float = 0.0
    effort: float = 100.0
    velocity: float = 2.0
    mimic: tuple[str, float, float] | None = None  # (joint, multiplier, offset)


def _f(v: float) -> str:
    return f"{float(v):.6g}"


def _v(vs: tuple[float, ...] | np.ndarray) -> str:
    return " ".join(_f(v) for v in vs)


def _shape_xml(s: Shape) -> str:
    if s.kind == "box":
        geo = f'<box size="{_v(s.size)}"/>'
    elif s.kind == "cylinder":
        geo = f'<cylinder radius="{_f(s.size[0])}" length="{_f(s.size[1])}"/>'
    else:
        geo = f'<sphere radius="{_f(s.size[0])}"/>'
    return (
        f'    <collision>\n      <origin xyz="{_v(s.xyz)}" rpy="{_v(s.rpy)}"/>\n'
        f"      <geometry>{geo}</geometry>\n    </collision>\n"
    )


def write_urdf(name: str, links: list[Link], joints: list[Joint], header: str = "") -> str:
    """The URDF text of a robot made of ``links`` and ``joints`` (first link = root)."""
    out = ['<?xml version="1.0"?>\n']
    if header:
        out.append(f"<!-- {header} -->\n")
    out.append(f"<robot name={quoteattr(name)}>\n")
    for link in links:
        com, inertia = link.inertial()
        out.append(f"  <link name={quoteattr(link.name)}>\n")
        out.append(
            f'    <inertial>\n      <origin xyz="{_v(com)}" rpy="0 0 0"/>\n'
            f'      <mass value="{_f(link.mass)}"/>\n'
            f'      <inertia ixx="{_f(inertia[0, 0])}" ixy="{_f(inertia[0, 1])}" ixz="{_f(inertia[0, 2])}" '
            f'iyy="{_f(inertia[1, 1])}" iyz="{_f(inertia[1, 2])}" izz="{_f(inertia[2, 2])}"/>\n'
            f"    </inertial>\n"
        )
        for s in link.shapes:
            out.append(_shape_xml(s))
        out.append("  </link>\n")
    for j in joints:
        out.append(f"  <joint name={quoteattr(j.name)} type={quoteattr(j.kind)}>\n")
        out.append(f'    <parent link={quoteattr(j.parent)}/>\n    <child link={quoteattr(j.child)}/>\n')
        out.append(f'    <origin xyz="{_v(j.xyz)}" rpy="{_v(j.rpy)}"/>\n')
        if j.kind != "fixed":
            out.append(f'    <axis xyz="{_v(j.axis)}"/>\n')
            out.append(
                f'    <limit lower="{_f(j.lower)}" upper="{_f(j.upper)}" effort="{_f(j.effort)}" '
                f'velocity="{_f(j.velocity)}"/>\n'
            )
            out.append('    <dynamics damping="0.0" friction="0.0"/>\n')
        if j.mimic is not None:
            out.append(
                f"    <mimic joint={quoteattr(j.mimic[0])} multiplier=\"{_f(j.mimic[1])}\" "
                f'offset="{_f(j.mimic[2])}"/>\n'
            )
        out.append("  </joint>\n")
    out.append("</robot>\n")
    return "".join(out)
