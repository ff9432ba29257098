"""Objects on the table: segmentation and tracking through the video, by registry backend.

Backends (``OBJECT_SEGMENTERS``):

- ``geometric`` (default): in the first frames, the workspace points above the table that are not
  hand are clustered (DBSCAN) into objects; each object keeps a point model (fused from the
  frames where it is seen) and is tracked by ICP. Each frame's ICP starts from two guesses,
  the object staying put and the object moving with the hand, so it follows the source when it
  is lifted and occluded by the hand; the better registration wins. An object near the hand
  whose place the camera now sees through (free space where it stood) has been picked up and
  moves with the hand, even when the hand hides it from the camera. A frame's mask is the set of
  observed pixels within a few mm of the registered model (plus adjacent pixels without depth).
- ``masks-dir``: instance masks from ``masks/`` (an external segmenter); ids are objects, the
  points under each mask are that object's cloud; the motion is still registered by ICP.

Roles come from the data: the object that moves the most with the hand is the source.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from vil_app.errors import VilError
from vil_app.geometry.se3 import apply_T
from vil_app.perception.hand import FrameObservation, HandFrame
from vil_app.perception.scene import icp_point_to_point
from vil_app.registry import Registry


@dataclass(frozen=True)
class ObjectsConfig:
    """Object segmentation and tracking."""

    backend: str = "geometric"
    """``geometric`` (clusters + ICP tracking) or ``masks-dir`` (precomputed masks + ICP)."""
    cluster_eps_m: float = 0.02
    """DBSCAN neighbourhood of the first-frame clustering."""
    min_object_points: int = 40
    merge_xy_m: float = 0.03
    """Clusters closer than this in the table plane are one object."""
    """Clusters with fewer points are ignored (noise, flying pixels)."""
    init_frames: int = 10
    """Frames searched (from the start) for a frame showing at least two objects."""
    hand_margin_px: int = 2
    """The hand mask is grown by this many pixels before hand pixels are removed."""
    icp_max_dist_m: float = 0.015
    icp_fine_dist_m: float = 0.006
    icp_iterations: int = 20
    crop_margin_m: float = 0.05
    """Observed points farther than this from an object's predicted model are ignored by its ICP."""
    assign_dist_m: float = 0.008
    """Observed points this close to a registered model belong to that object (masks)."""
    min_fitness: float = 0.25
    """Registrations explaining less than this share of the visible model are rejected."""
    model_voxel_m: float = 0.003
    model_max_points: int = 6000
    follow_hand_dist_m: float = 0.06
    """An object closer than this to the fitted hand also tries the 'moves with the hand' guess."""
    held_icp_max_m: float = 0.02
    held_icp_max_deg: float = 10.0
    """While held, ICP may correct the hand's motion by at most this much (else the hand's
    motion is used as it is)."""
    stay_margin: float = 0.1
    """A registration must explain this share more points than 'the object did not move'
    before the object is moved (partial views under occlusion make ICP slide)."""
    footprint_min_height_m: float = -0.004
    """Low points (e.g. a container's floor) inside a resting object's footprint belong to it."""
    free_space_margin_m: float = 0.01
    """A model point is 'seen through' where the camera measures depth this much beyond it."""
    vacated_share: float = 0.15
    """An object near the hand has left its place once this share of its model's points (at the
    pose it rests in) is seen through: the camera sees the table behind it. It is then picked up:
    it moves with the hand even when the hand hides it (a mug grasped at the rim from above showed
    5-20 of its points while carried, too few to register; resting models are seen through at
    0-4 %). Only the first pick-up: after a release the object is tracked as before (applied to
    re-grasps too, it moved a bottle with the hand's pose of the wrong frame after a spurious
    release mid-transport)."""
    anchor_still_m: float = 0.005
    """The hand is at rest (grasping a hidden object) below this motion per frame."""


@dataclass(frozen=True, eq=False)
class ObjectTrack:
    """One object through the video. ``T_world_obj[t]`` maps the object's pose in the first
    frame of tracking to frame t (identity at the start: the 'object frame' is the world frame at
    the start); ``model_points`` are in that frame."""

    name: str
    T_world_obj: np.ndarray
    """(N, 4, 4) pose of the object relative to where it was when tracking started."""
    masks: np.ndarray
    """(N, H, W) bool visible-pixel masks."""
    fitness: np.ndarray
    """(N,) share of the visible model explained by the observation (0 where not seen)."""
    n_visible: np.ndarray
    """(N,) observed points assigned to the object."""
    model_points: np.ndarray
    """(M, 3) fused points in the object frame (the world at the start)."""
    seen_points: tuple[np.ndarray, ...]
    """Per frame, the observed points (world) assigned to the object."""
    color: np.ndarray
    """Median RGB of the object's pixels."""


class ObjectSegmenter(Protocol):
    def step(self, obs: FrameObservation, hand: HandFrame) -> None: ...

    def finish(self) -> list[ObjectTrack]: ...


OBJECT_SEGMENTERS: Registry[Callable[..., ObjectSegmenter]] = Registry("object segmenter")


def _pcd(points: np.ndarray):
    import open3d as o3d

    return o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(points, np.float64)))


def _icp(src: np.ndarray, dst: np.ndarray, init: np.ndarray, cfg: ObjectsConfig) -> tuple[np.ndarray, float, float]:
    """Point-to-point ICP of model points ``src`` (object frame) onto ``dst`` (world) from
    ``init``; returns the pose, fitness (share of src matched) and inlier RMSE."""
    return icp_point_to_point(src, dst, init, cfg.icp_max_dist_m, cfg.icp_fine_dist_m, cfg.icp_iterations)


def _nearest(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Distance from each point of ``a`` to its nearest point of ``b``."""
    from scipy.spatial import cKDTree

    if len(b) == 0:
        return np.full(len(a), np.inf)
    return cKDTree(b).query(a, k=1)[0]


def _seen_through_share(points_world: np.ndarray, obs: FrameObservation, margin_m: float) -> float:
    """Share of ``points_world`` (an object's model at a hypothesised pose) in front of which the
    camera measured a surface more than ``margin_m`` farther away: free-space evidence that the
    object is not there. Points hidden by something nearer (the hand, the object's own front)
    are no evidence either way."""
    from vil_app.perception.scene import project

    uv, z = project(points_world, obs.K, obs.T_world_cam)
    u, v = np.round(uv[:, 0]).astype(int), np.round(uv[:, 1]).astype(int)
    inside = (z > 0) & (u >= 0) & (v >= 0) & (u < obs.depth.shape[1]) & (v < obs.depth.shape[0])
    d = obs.depth[v[inside], u[inside]]
    measured = d > 0
    if not measured.any():
        return 0.0
    return float((d[measured] > z[inside][measured] + margin_m).mean())


def _voxel(points: np.ndarray, size: float, max_points: int) -> np.ndarray:
    p = np.asarray(_pcd(points).voxel_down_sample(size).points)
    if len(p) > max_points:
        p = p[np.linspace(0, len(p) - 1, max_points).astype(int)]
    return p


def _footprint(points: np.ndarray, table) -> np.ndarray | None:
    """Convex outline (CCW, table frame x-y) of an object's points projected on the table."""
    from scipy.spatial import ConvexHull

    T = table.T_world_table
    xy = (points - T[:3, 3]) @ T[:3, :2]
    try:
        return xy[ConvexHull(xy).vertices]
    except Exception:  # degenerate (collinear) outline
        return None


def _fill_edges(mask: np.ndarray, depth_valid: np.ndarray, claimed: np.ndarray) -> np.ndarray:
    """Grow a mask into adjacent pixels without depth (the sensor drops object edge pixels)."""
    from scipy import ndimage

    grow = ndimage.binary_dilation(mask, iterations=1) & ~depth_valid & ~claimed
    return mask | grow


@dataclass
class _Obj:
    name: str
    model: np.ndarray
    T: np.ndarray
    color: np.ndarray
    poses: list[np.ndarray]
    masks: list[np.ndarray]
    fitness: list[float]
    n_vis: list[int]
    seen: list[np.ndarray]
    held: bool = False
    footprint: np.ndarray | None = None
    anchor_palm: np.ndarray | None = None
    """The palm pose when the object was last seen in its place (free-space test)."""
    carried: bool = False
    """The object has been held at some frame (the free-space test only finds the pick-up)."""


class _TrackerBase:
    """ICP tracking shared by both backends."""

    def __init__(self, cfg: ObjectsConfig) -> None:
        self.cfg = cfg
        self.objs: list[_Obj] = []
        self.n_frames = 0
        self.prev_palm: np.ndarray | None = None
        self.shape: tuple[int, int] | None = None
        self.pending: list[tuple[int, tuple[int, int]]] = []

    @staticmethod
    def _free_points(obs: FrameObservation, hand: HandFrame, margin_px: int) -> tuple[np.ndarray, np.ndarray]:
        from scipy import ndimage

        pw = obs.points_world
        valid = np.isfinite(pw[..., 0])
        ws = np.zeros(valid.shape, bool)
        ws[valid] = obs.table.in_workspace(pw[valid])
        hm = ndimage.binary_dilation(hand.mask, iterations=margin_px) if margin_px > 0 else hand.mask
        free = ws & ~hm
        return free, valid

    def _track(self, obs: FrameObservation, hand: HandFrame, free: np.ndarray, valid: np.ndarray) -> None:
        cfg = self.cfg
        pw = obs.points_world
        v, u = np.nonzero(free)
        Q = pw[v, u]
        palm = None
        if hand.state is not None:
            palm = hand.state.T_world_wrist
        claimed = np.zeros(free.shape, bool)
        results = []
        for ob in self.objs:
            T_new, fit = self._decide(ob, Q, hand, palm, obs)
            results.append((ob, T_new, fit))
        # assign observed points to the nearest registered model
        dists = []
        for ob, T_new, _ in results:
            dists.append(_nearest(Q, apply_T(T_new, ob.model)) if len(Q) else np.zeros(0))
        D = np.stack(dists, 1) if dists and len(Q) else np.zeros((len(Q), len(results)))
        owner = np.argmin(D, axis=1) if len(Q) else np.zeros(0, int)
        close = D[np.arange(len(Q)), owner] < cfg.assign_dist_m if len(Q) else np.zeros(0, bool)
        for k, (ob, T_new, fit) in enumerate(results):
            sel = close & (owner == k)
            m = np.zeros(free.shape, bool)
            m[v[sel], u[sel]] = True
            claimed |= m
            ob.T = T_new
            ob.poses.append(T_new.copy())
            ob.fitness.append(fit)
            ob.n_vis.append(int(sel.sum()))
            ob.seen.append(Q[sel].copy())
            ob.masks.append(m)
            if sel.sum() >= cfg.min_object_points and fit >= cfg.min_fitness:
                new = apply_T(np.linalg.inv(T_new), Q[sel])
                far = _nearest(new, ob.model) > cfg.model_voxel_m * 1.5
                if far.any():
                    ob.model = _voxel(np.concatenate([ob.model, new[far]]), cfg.model_voxel_m, cfg.model_max_points)
        hand_px = hand.mask
        for ob in self.objs:
            if ob.footprint is not None and np.linalg.norm(ob.T[:3, 3]) < 0.005:
                ob.masks[-1] |= self._footprint_pixels(obs, ob, valid & ~claimed & ~hand_px)
            claimed |= ob.masks[-1]
        for ob in self.objs:
            ob.masks[-1] = _fill_edges(ob.masks[-1], valid, claimed & ~ob.masks[-1])
        self.prev_palm = palm if palm is not None else self.prev_palm

    def _matches(self, ob: "_Obj", Q: np.ndarray, T: np.ndarray) -> tuple[int, np.ndarray]:
        """Observed points within the assignment distance of the model at ``T`` (and the crop)."""
        cfg = self.cfg
        pred = apply_T(T, ob.model)
        lo, hi = pred.min(0) - cfg.crop_margin_m, pred.max(0) + cfg.crop_margin_m
        sel = np.all((Q >= lo) & (Q <= hi), axis=1)
        if sel.sum() == 0:
            return 0, sel
        return int((_nearest(Q[sel], pred) < cfg.assign_dist_m).sum()), sel

    def _decide(self, ob: "_Obj", Q: np.ndarray, hand: HandFrame, palm: np.ndarray | None,
                obs: FrameObservation) -> tuple[np.ndarray, float]:
        """The object's pose in this frame: stay, move with the hand (ICP-refined near the hand's
        motion) or, when free, wherever ICP takes it; with hysteresis between staying and held."""
        cfg = self.cfg
        n_stay, sel_stay = self._matches(ob, Q, ob.T)
        hand_guess = None
        if palm is not None and self.prev_palm is not None and hand.state is not None:
            pts_now = apply_T(ob.T, ob.model[:: max(1, len(ob.model) // 300)])
            d_hand = np.linalg.norm(pts_now[:, None] - hand.state.keypoints[None], axis=-1).min()
            if d_hand < cfg.follow_hand_dist_m or ob.held:
                hand_guess = palm @ np.linalg.inv(self.prev_palm) @ ob.T
        cands: list[tuple[int, np.ndarray, float, str]] = []
        n_raw = 0
        if hand_guess is not None:
            n_g, sel = self._matches(ob, Q, hand_guess)
            T_h, fit_h = hand_guess, 0.0
            if sel.sum() >= 10:
                T_i, fit_i, _ = _icp(ob.model, Q[sel], hand_guess, cfg)
                dT = np.linalg.inv(hand_guess) @ T_i
                ang = np.degrees(np.arccos(np.clip((np.trace(dT[:3, :3]) - 1) / 2, -1, 1)))
                if np.linalg.norm(dT[:3, 3]) < cfg.held_icp_max_m and ang < cfg.held_icp_max_deg:
                    T_h, fit_h = T_i, fit_i
            n_h, _ = self._matches(ob, Q, T_h)
            cands.append((n_h, T_h, fit_h, "hand"))
            n_raw = n_g
        if not ob.held and sel_stay.sum() >= 10:
            T_f, fit_f, _ = _icp(ob.model, Q[sel_stay], ob.T, cfg)
            n_f, _ = self._matches(ob, Q, T_f)
            cands.append((n_f, T_f, fit_f, "free"))
        fit_stay = n_stay / max(1, len(ob.model))
        best = max(cands, key=lambda c: c[0]) if cands else None
        few = cfg.min_object_points // 2
        picked_up = None
        if not ob.carried and hand_guess is not None:
            picked_up = self._picked_up_unseen(ob, palm, obs, n_stay >= few)
        if ob.held:
            hand_c = next((c for c in cands if c[3] == "hand"), None)
            if hand_c is None:
                return ob.T, 0.0
            # released when staying put explains the view better than moving with the hand does
            if n_stay >= few and n_stay > n_raw * (1 + cfg.stay_margin) + 5:
                ob.held = False  # let go: the object stays while the hand leaves
                return ob.T, fit_stay
            return hand_c[1], hand_c[2]
        if best is None or best[0] < few or best[0] <= n_stay * (1 + cfg.stay_margin) + 5:
            if picked_up is not None:  # too little of it is seen to register, but its place is empty
                ob.held = ob.carried = True
                return picked_up, self._matches(ob, Q, picked_up)[0] / max(1, len(ob.model))
            return ob.T, fit_stay
        step = np.linalg.norm(best[1][:3, 3] - ob.T[:3, 3])
        if best[3] == "hand" and step > 0.002:
            ob.held = ob.carried = True
        return best[1], best[2]

    def _picked_up_unseen(self, ob: "_Obj", palm: np.ndarray, obs: FrameObservation, seen_in_place: bool) -> np.ndarray | None:
        """Free-space test of an object near the hand that was never carried: where its place is
        seen through, the pose it has if it went with the hand since it was last seen in place
        (None while it is in its place, or where that pose is seen through as well)."""
        cfg = self.cfg
        seen_through = _seen_through_share(apply_T(ob.T, ob.model), obs, cfg.free_space_margin_m)
        palm_still = np.linalg.norm(palm[:3, 3] - self.prev_palm[:3, 3]) < cfg.anchor_still_m
        if seen_through < cfg.vacated_share / 3 and (seen_in_place or palm_still):
            # seen in its place, or hidden there by a hand at rest on it (grasping): the hand's
            # pose it is carried from, should its place turn out empty later
            ob.anchor_palm = palm
            return None
        if seen_through < cfg.vacated_share or ob.anchor_palm is None:
            return None
        T_h = palm @ np.linalg.inv(ob.anchor_palm) @ ob.T
        if _seen_through_share(apply_T(T_h, ob.model), obs, cfg.free_space_margin_m) >= 0.5 * seen_through:
            return None
        return T_h

    def _footprint_pixels(self, obs: FrameObservation, ob: "_Obj", allowed: np.ndarray) -> np.ndarray:
        """Pixels low over the table inside the object's resting footprint (a container's floor)."""
        from vil_app.perception.scene import _inside_convex

        out = np.zeros(allowed.shape, bool)
        v, u = np.nonzero(allowed)
        if len(v) == 0:
            return out
        P = obs.points_world[v, u]
        T_t = obs.table.T_world_table
        xy = (P - T_t[:3, 3]) @ T_t[:3, :2]
        lo, hi = ob.footprint.min(0), ob.footprint.max(0)
        box = np.all((xy >= lo) & (xy <= hi), axis=1)
        h = obs.table.height(P[box])
        cand = (h > self.cfg.footprint_min_height_m) & (h < obs.table.cfg.workspace_min_height_m + 0.01)
        if not cand.any():
            return out
        bidx = np.nonzero(box)[0][cand]
        inside = _inside_convex(xy[bidx], ob.footprint, -0.004)
        idx = bidx[inside]
        out[v[idx], u[idx]] = True
        return out

    def _pad_pending(self) -> None:
        """Frames before the objects were found get the first poses and empty masks."""
        for ob in self.objs:
            for _ in range(len(self.pending)):
                ob.poses.insert(0, np.eye(4))
                ob.masks.insert(0, np.zeros(self.shape, bool))
                ob.fitness.insert(0, 0.0)
                ob.n_vis.insert(0, 0)
                ob.seen.insert(0, np.zeros((0, 3)))
        self.pending = []

    def finish(self) -> list[ObjectTrack]:
        self._pad_pending()
        return [
            ObjectTrack(name=ob.name, T_world_obj=np.stack(ob.poses), masks=np.stack(ob.masks), fitness=np.asarray(ob.fitness),
                        n_visible=np.asarray(ob.n_vis), model_points=ob.model, seen_points=tuple(ob.seen), color=ob.color)
            for ob in self.objs
        ]


@OBJECT_SEGMENTERS.register("geometric")
class GeometricSegmenter(_TrackerBase):
    """Clusters above the table in the first frames, then ICP tracking."""

    def __init__(self, cfg: ObjectsConfig, demo: object | None = None) -> None:
        super().__init__(cfg)
        self.failed_frames: list[int] = []
        self.found_counts: list[int] = []

    def step(self, obs: FrameObservation, hand: HandFrame) -> None:
        cfg = self.cfg
        self.shape = obs.depth.shape
        free, valid = self._free_points(obs, hand, cfg.hand_margin_px)
        if not self.objs:
            clusters = self._clusters(obs, free)
            # drop clusters that are mostly hand/arm fringe (pixels next to the hand mask)
            from scipy import ndimage

            near_hand = ndimage.binary_dilation(hand.mask, iterations=3 + cfg.hand_margin_px).reshape(-1)
            clusters = [c for c in clusters if near_hand[c[0]].mean() < 0.5]
            self.found_counts.append(len(clusters))
            if len(clusters) >= 2 or obs.index >= cfg.init_frames - 1:
                if len(clusters) < 2:
                    raise VilError(
                        f"found {len(clusters)} object(s) on the table in frames 0-{obs.index} "
                        f"(objects per frame: {self.found_counts}); a demonstration needs a source and a target "
                        "object separated on the table, both in view", stage="perception")
                for k, (idx, pts) in enumerate(clusters):
                    col = np.median(obs.rgb.reshape(-1, 3)[idx], axis=0)
                    self.objs.append(_Obj(f"object_{k}", _voxel(pts, cfg.model_voxel_m, cfg.model_max_points), np.eye(4),
                                          col, [], [], [], [], [], footprint=_footprint(pts, obs.table)))
                self._pad_pending()
            else:
                self.pending.append((obs.index, obs.depth.shape))
                return
        self._track(obs, hand, free, valid)

    def _clusters(self, obs: FrameObservation, free: np.ndarray) -> list[tuple[np.ndarray, np.ndarray]]:
        cfg = self.cfg
        flat = np.nonzero(free.reshape(-1))[0]
        pts = obs.points_world.reshape(-1, 3)[flat]
        if len(pts) < cfg.min_object_points:
            return []
        labels = np.asarray(_pcd(pts).cluster_dbscan(cfg.cluster_eps_m, 8, print_progress=False))
        groups = [np.nonzero(labels == lab)[0] for lab in range(labels.max() + 1 if len(labels) else 0)]
        groups = [g for g in groups if len(g) >= 8]
        # parts of one object split by missing depth (rims, edges): merge clusters that touch in
        # the table plane (objects stand apart on the table)
        T = obs.table.T_world_table
        xy = (pts - T[:3, 3]) @ T[:3, :2]
        merged = True
        while merged and len(groups) > 1:
            merged = False
            from scipy.spatial import cKDTree

            for a in range(len(groups)):
                ta = cKDTree(xy[groups[a]])
                for b in range(a + 1, len(groups)):
                    if ta.query(xy[groups[b]], k=1)[0].min() < cfg.merge_xy_m:
                        groups[a] = np.concatenate([groups[a], groups[b]])
                        groups.pop(b)
                        merged = True
                        break
                if merged:
                    break
        out = [(flat[g], pts[g]) for g in groups if len(g) >= cfg.min_object_points]
        out.sort(key=lambda c: -len(c[1]))
        return out


@OBJECT_SEGMENTERS.register("masks-dir")
class MasksDirSegmenter(_TrackerBase):
    """Instance masks from ``masks/`` (one id per object, 0 = background); each id's points are
    that object's observation, and its motion is registered by ICP against its fused model."""

    def __init__(self, cfg: ObjectsConfig, demo: object | None = None) -> None:
        super().__init__(cfg)
        if demo is None or getattr(demo, "mask_paths", None) is None:
            path = getattr(demo, "path", "the demo directory")
            raise VilError(f"object backend 'masks-dir' needs {path}/masks/ (per-frame instance masks, "
                           "0 = background); it is missing. Use objects.backend=geometric instead.", stage="perception")
        self.demo = demo
        self.ids: list[int] = []

    def step(self, obs: FrameObservation, hand: HandFrame) -> None:
        cfg = self.cfg
        self.shape = obs.depth.shape
        inst = self.demo.mask(obs.index)
        pw = obs.points_world
        valid = np.isfinite(pw[..., 0])
        free, _ = self._free_points(obs, hand, 0)
        ids = [int(i) for i in np.unique(inst) if i != 0]
        if not self.objs:
            good = [i for i in ids if ((inst == i) & valid & free).sum() >= cfg.min_object_points]
            if len(good) >= 2 or obs.index >= cfg.init_frames - 1:
                if len(good) < 2:
                    raise VilError(f"masks/ shows {len(good)} object(s) with enough depth in frames 0-{obs.index}; "
                                   "a demonstration needs a source and a target object", stage="perception")
                for i in good:
                    m = (inst == i) & valid & free
                    self.ids.append(i)
                    col = np.median(obs.rgb[m], axis=0)
                    self.objs.append(_Obj(f"mask_{i}", _voxel(pw[m], cfg.model_voxel_m, cfg.model_max_points), np.eye(4),
                                          col, [], [], [], [], []))
                self._pad_pending()
            else:
                self.pending.append((obs.index, obs.depth.shape))
                return
        palm = hand.state.T_world_wrist if hand.state is not None else None
        for ob, i in zip(self.objs, self.ids):
            m = (inst == i) & valid
            pts = pw[m]
            guesses = [ob.T]
            if palm is not None and self.prev_palm is not None:
                guesses.append(palm @ np.linalg.inv(self.prev_palm) @ ob.T)
            T_new, fit = ob.T, 0.0
            if len(pts) >= 10:
                cands = [_icp(ob.model, pts, g, cfg) for g in guesses]
                T_new, fit, _ = max(cands, key=lambda c: c[1] - 20.0 * c[2])
            ob.T = T_new
            ob.poses.append(T_new.copy())
            ob.fitness.append(fit)
            ob.n_vis.append(int(m.sum()))
            ob.seen.append(pts.copy())
            ob.masks.append(inst == i)
        self.prev_palm = palm if palm is not None else self.prev_palm


def assign_roles(tracks: list[ObjectTrack], hand_near: Callable[[ObjectTrack], float]) -> tuple[ObjectTrack, ObjectTrack]:
    """Source = the object that moved the most (and came close to the hand); target = the largest
    of the others that stayed (the reference)."""
    if len(tracks) < 2:
        raise VilError(f"found only {len(tracks)} object(s); need a source and a target", stage="perception")

    def motion(t: ObjectTrack) -> float:
        c = t.model_points.mean(0)
        pos = np.einsum("nij,j->ni", t.T_world_obj[:, :3, :3], c) + t.T_world_obj[:, :3, 3]
        return float(np.linalg.norm(pos - pos[0], axis=1).max())

    moves = [motion(t) for t in tracks]
    src_i = int(np.argmax(moves))
    rest = [t for i, t in enumerate(tracks) if i != src_i]
    tgt = max(rest, key=lambda t: len(t.model_points))
    return tracks[src_i], tgt
