"""The carried source kept clear of the target on the way to the goal.

The demonstrated primitive brings the hand to a pose a few centimetres above the goal; for a
mug placed into a container, that pose holds the mug below the container's rim, and the last
part of the primitive swept it sideways into the wall (traced: the mug turned 60 deg in the
hand and shifted 6 cm there, and the container was pushed 3-10 cm). Here every waypoint at
which the carried source is over the target (in plan view, within ``margin``) is raised until
the source's lowest point is ``clearance`` above the target's highest point, so that the source
crosses the rim above it and only the final straight line, down from above the goal, enters."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from vil_app.geometry.se3 import invert_T


@dataclass(frozen=True)
class TransportClearance:
    """Raises hand poses (world) so that the source they carry clears the target from above."""

    T_grasp: np.ndarray
    """(4, 4) the hand's pose at the grasp; the source then is at ``source_points``."""
    source_points: np.ndarray
    """(N, 3) the source (world) as it sat when grasped."""
    target_points: np.ndarray
    """(M, 3) the target (world)."""
    clearance: float = 0.02
    """Height (m) of the source's lowest point over the target's highest, where over it."""
    margin: float = 0.04
    """A source point within this distance (m, plan view) of a target point is over the target."""

    def __post_init__(self) -> None:
        tgt = np.asarray(self.target_points, dtype=np.float64).reshape(-1, 3)
        object.__setattr__(self, "_tree", cKDTree(tgt[:, :2]) if len(tgt) else None)
        object.__setattr__(self, "_top", float(tgt[:, 2].max()) if len(tgt) else -np.inf)
        object.__setattr__(self, "_inv_grasp", invert_T(np.asarray(self.T_grasp, dtype=np.float64)))

    def carried(self, T_hand: np.ndarray) -> np.ndarray:
        """(N, 3) the source's points with the hand at ``T_hand`` (rigidly held)."""
        D = T_hand @ self._inv_grasp
        return self.source_points @ D[:3, :3].T + D[:3, 3]

    def raise_needed(self, T_hand: np.ndarray) -> float:
        """How far (m) the hand at ``T_hand`` must rise for the carried source to clear the
        target; 0 where the source is not over the target or already above it."""
        if self._tree is None:
            return 0.0
        pts = self.carried(T_hand)
        d, _ = self._tree.query(pts[:, :2], distance_upper_bound=self.margin)
        over = np.isfinite(d)
        if not over.any():
            return 0.0
        return max(0.0, self._top + self.clearance - float(pts[over, 2].min()))

    def raised(self, T_hand: np.ndarray) -> np.ndarray:
        """``T_hand`` moved straight up by ``raise_needed``."""
        T = np.array(T_hand, dtype=np.float64)
        T[2, 3] += self.raise_needed(T)
        return T
