"""The robot hand as the grasping code sees it, read from ``robots/<hand>/hand.yaml``: the hand
frame (docs/hand_frame.md), closing axis, grasp centre (as a function of the grasped width),
aperture, a box collision model of the open hand (palm + one box per finger), the closing region
and the keypoints P^k. Nothing about the hand is written in code; it all comes from the file."""

from __future__ import annotations

import functools
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np
import yaml

from vil_app.errors import VilError
from vil_app.paths import robots_dir

Side = Literal["right", "left"]
DEFAULT_HAND = "armar_de_hand"


@dataclass(frozen=True, eq=False)
class HandBox:
    """An oriented box in the hand frame: ``T_hand_box`` (4x4) and ``half_extents`` (3,)."""

    name: str
    T_hand_box: np.ndarray
    half_extents: np.ndarray


@dataclass(frozen=True, eq=False)
class HandGeometry:
    """Everything the sampler, retargeting and evaluator need about one robot hand (one side).

    ``closing_axis`` (unit, hand frame): the direction the object is squeezed along, pointing
    from the thumb side to the finger side. ``grasp_centre_table`` rows are ``[width, x, y, z]``
    (where an object of that width sits when the hand closes). ``collision_boxes`` model the
    open hand; ``closing_region`` must contain part of the object for a grasp to close on it.
    """

    name: str
    side: str
    thumb_preshape: float
    closing_axis: np.ndarray
    grasp_centre_nominal: np.ndarray
    grasp_centre_table: np.ndarray
    min_width: float
    aperture: float
    collision_boxes: tuple[HandBox, ...]
    closing_region: HandBox
    keypoint_names: tuple[str, ...]
    keypoints: np.ndarray
    palm_size: np.ndarray
    palm_centre: np.ndarray
    finger_base_y: float

    def grasp_centre(self, width: float | np.ndarray) -> np.ndarray:
        """Grasp centre(s) in the hand frame for grasped width(s): (3,) or (N, 3)."""
        w = np.asarray(width, dtype=np.float64)
        tab = self.grasp_centre_table
        out = np.stack([np.interp(w, tab[:, 0], tab[:, i]) for i in (1, 2, 3)], axis=-1)
        return out

    def box(self, name: str) -> HandBox:
        for b in self.collision_boxes:
            if b.name == name:
                return b
        raise KeyError(name)


def box_contains(box: HandBox, points_hand: np.ndarray, margin: float = 0.0) -> np.ndarray:
    """``(..., M)`` bool: points ``(..., M, 3)`` in the hand frame lie inside ``box`` shrunk by
    ``margin`` on every side."""
    R = box.T_hand_box[:3, :3]
    local = (points_hand - box.T_hand_box[:3, 3]) @ R
    return np.all(np.abs(local) < box.half_extents - margin, axis=-1)


def box_shell_points(box: HandBox, spacing: float) -> np.ndarray:
    """Points on the faces of ``box`` (grid with at most ``spacing`` between neighbours), in the
    hand frame, corners and edges included."""
    h = box.half_extents
    axes = [np.linspace(-h[i], h[i], max(2, int(np.ceil(2 * h[i] / spacing)) + 1)) for i in range(3)]
    pts = []
    for i in range(3):
        j, k = [a for a in range(3) if a != i]
        gj, gk = np.meshgrid(axes[j], axes[k], indexing="ij")
        for s in (-1.0, 1.0):
            p = np.zeros((gj.size, 3))
            p[:, i] = s * h[i]
            p[:, j] = gj.ravel()
            p[:, k] = gk.ravel()
            pts.append(p)
    local = np.unique(np.round(np.concatenate(pts), 9), axis=0)
    return local @ box.T_hand_box[:3, :3].T + box.T_hand_box[:3, 3]


def _vec(d: dict, key: str, where: Path, n: int = 3) -> np.ndarray:
    try:
        v = np.asarray(d[key], dtype=np.float64)
    except KeyError:
        raise VilError(f"{where}: missing key {key!r}; regenerate it (python -m vil_app.robots.armar_de_description)") from None
    if v.shape != (n,):
        raise VilError(f"{where}: {key!r} must have {n} numbers, got {d[key]!r}")
    return v


def _box(name: str, centre: np.ndarray, R: np.ndarray, size: np.ndarray) -> HandBox:
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = centre
    return HandBox(name=name, T_hand_box=T, half_extents=np.asarray(size, dtype=np.float64) / 2.0)


def parse_hand_yaml(data: dict, where: Path, side: Side = "right", thumb_preshape: float = 0.0) -> HandGeometry:
    """HandGeometry from the mapping in a hand.yaml (see robots/armar_de_hand/hand.yaml).

    ``thumb_preshape`` (actuator value in [0, 1]) bends the thumb of the collision model as the
    hand holds it during the approach (the sim trial's ``preshape_thumb``)."""
    if not 0.0 <= thumb_preshape <= 1.0:
        raise VilError(f"thumb_preshape must be in [0, 1], got {thumb_preshape}")
    if side not in ("right", "left"):
        raise VilError(f"hand side must be 'right' or 'left', got {side!r}")
    mirror = np.diag([-1.0, 1.0, 1.0]) if side == "left" else np.eye(3)
    try:
        closing = _vec(data, "closing_axis", where)
        closing = mirror @ (closing / np.linalg.norm(closing))
        gc = mirror @ _vec(data, "grasp_centre", where)
        table = np.asarray(data["grasp_centre_by_width"]["rows"], dtype=np.float64)
        if table.ndim != 2 or table.shape[1] != 4:
            raise VilError(f"{where}: grasp_centre_by_width.rows must be [width, x, y, z] rows")
        table = table[np.argsort(table[:, 0])].copy()
        table[:, 1:] = table[:, 1:] @ mirror.T
        palm = data["palm"]
        palm_size = _vec(palm, "size", where)
        palm_centre = mirror @ _vec(palm, "centre", where)
        boxes = [_box("palm", palm_centre, np.eye(3), palm_size)]
        fingers = data["fingers"]
        base_ys = []
        for fname, f in fingers.items():
            base = mirror @ _vec(f, "base", where)
            length, width, thick = float(f["length"]), float(f["width"]), float(f["thickness"])
            if "open_tilt" in f:
                # The open thumb leans from +z towards -y by open_tilt, its pad facing the fingers;
                # its joints curl it about hand -x towards the pad by preshape * closed_angle.
                a = float(f["open_tilt"])
                segs = [float(v) for v in f["segments"]]
                closed = [float(v) for v in f["closed_angles"]]
                p = base.copy()
                q = 0.0
                for si, (seg, qc) in enumerate(zip(segs, closed)):
                    q += thumb_preshape * qc
                    along = np.array([0.0, -np.sin(a - q), np.cos(a - q)])
                    pad = np.array([0.0, np.cos(a - q), np.sin(a - q)])
                    R = np.stack([np.cross(along, pad), along, pad], axis=1)
                    boxes.append(_box(f"{fname}_{si}", p + along * seg / 2.0, R, np.array([width, seg, thick])))
                    p = p + along * seg
            else:
                base_ys.append(float(base[1]))
                R = np.eye(3)  # open finger extends along +y, thickness along z
                along = np.array([0.0, 1.0, 0.0])
                boxes.append(_box(fname, base + along * length / 2.0, R, np.array([width, length, thick])))
        cv = data["closing_volume"]
        lo = _vec(cv, "min", where) @ mirror.T
        hi = _vec(cv, "max", where) @ mirror.T
        lo, hi = np.minimum(lo, hi), np.maximum(lo, hi)
        closing_region = _box("closing_region", 0.5 * (lo + hi), np.eye(3), hi - lo)
        kp_key = "keypoints_left" if side == "left" and "keypoints_left" in data else "keypoints"
        kps = data[kp_key]
        names = tuple(str(k) for k in kps)
        kp = np.asarray([kps[k] for k in names], dtype=np.float64)
        if side == "left" and kp_key == "keypoints":
            kp = kp @ mirror.T
        geom = HandGeometry(
            name=str(where.parent.name),
            side=side,
            thumb_preshape=float(thumb_preshape),
            closing_axis=closing,
            grasp_centre_nominal=gc,
            grasp_centre_table=table,
            min_width=float(data["min_width"]),
            aperture=float(data["max_aperture"]),
            collision_boxes=tuple(boxes),
            closing_region=closing_region,
            keypoint_names=names,
            keypoints=kp,
            palm_size=palm_size,
            palm_centre=palm_centre,
            finger_base_y=float(np.mean(base_ys)) if base_ys else float(palm_centre[1] + palm_size[1] / 2),
        )
    except (KeyError, TypeError, ValueError) as e:
        raise VilError(f"{where} is not a valid hand description ({type(e).__name__}: {e}); regenerate it") from None
    if abs(float(closing[2])) > 1e-6:
        raise VilError(f"{where}: closing_axis must be perpendicular to the approach axis +z")
    return geom


@functools.lru_cache(maxsize=8)
def _load_cached(path: str, side: str, thumb_preshape: float) -> HandGeometry:
    p = Path(path)
    if not p.is_file():
        raise VilError(f"hand description {p} does not exist; generate it (python -m vil_app.robots.armar_de_description)")
    try:
        data = yaml.safe_load(p.read_text())
    except yaml.YAMLError as e:
        raise VilError(f"{p} is not valid YAML: {e}") from None
    if not isinstance(data, dict):
        raise VilError(f"{p} must hold a mapping")
    return parse_hand_yaml(data, p, side, thumb_preshape)  # type: ignore[arg-type]


def load_hand(
    name: str = DEFAULT_HAND, side: Side = "right", thumb_preshape: float = 0.0, path: str | Path | None = None
) -> HandGeometry:
    """The hand ``robots/<name>/hand.yaml`` (or an explicit ``path``), one side, with the
    collision model's thumb bent to ``thumb_preshape`` (pass the grasp trial's preshape)."""
    p = Path(path) if path is not None else robots_dir() / name / "hand.yaml"
    return _load_cached(str(p.resolve()), side, float(thumb_preshape))
