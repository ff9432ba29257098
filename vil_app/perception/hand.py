"""Hand: segmentation (colour + depth) and per-frame 3D pose estimation, by registry backend.

Backends (``HAND_ESTIMATORS``):

- ``fit`` (default): fits the articulated hand + forearm model to the segmented RGB-D points and
  the hand mask, warm-started from the previous frame (a fresh multi-start initialisation from
  the arm's axis when there is no usable previous frame);
- ``keypoints-file``: reads ``hand_keypoints.npz`` (21 MANO keypoints per frame, camera frame,
  from an external estimator) and fits the same model to them, so both give joint angles and the
  palm frame of docs/hand_frame.md.

Segmentation: a pixel is hand/arm when its chromaticity is close to the skin colour and its
point lies above the table (the table may have a skin-like wood colour; objects are separated
from the hand by colour). The forearm entering the view is part of the model, so it explains
the arm pixels instead of pulling the hand.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from vil_app.errors import VilError
from vil_app.objects import human_hand as hh
from vil_app.perception.hand_fit import FitConfig, HandFitter, HandState, initial_states
from vil_app.perception.scene import TablePlane
from vil_app.registry import Registry
from vil_app.rendering.camera import Intrinsics


@dataclass(frozen=True)
class HandConfig:
    """Hand segmentation and pose estimation."""

    backend: str = "fit"
    """``fit`` (model fit to RGB-D) or ``keypoints-file`` (``hand_keypoints.npz``)."""
    skin_rgb: tuple[int, int, int] = hh.SKIN_RGB
    """Reference skin colour; only its chromaticity is used (shading changes brightness)."""
    chroma_tolerance: float = 0.035
    """Maximum distance in (r, g) chromaticity from the reference skin colour."""
    min_intensity: int = 60
    """Darker pixels (sum of R, G, B) are not classified."""
    min_height_m: float = 0.015
    """Hand pixels must lie this far above the table plane."""
    min_pixels: int = 120
    """Fewer hand/arm pixels than this: the hand counts as not visible in the frame."""
    min_confidence: float = 0.5
    """Below this confidence a frame's fit is not used (and tracking re-initialises)."""
    model_mask_m: float = 0.006
    """Pixels this close to the fitted hand surface are hand pixels too (not object)."""
    reinit_after_missing: int = 3
    """Frames without a usable fit after which the next fit starts fresh."""
    reinit_every: int = 4
    """While tracking with low confidence, a fresh initialisation is tried at most every this
    many frames."""
    recheck_every: int = 10
    """Every this many frames a fresh initialisation competes with the tracked hand; it replaces
    it when its loss is below ``recheck_ratio`` times the tracked one. With 15, the bundled
    pour_bottle demo's hand was tracked 5-8 cm off for 30 frames of the transport, at high
    confidence, after a recheck took a wrong fit (primitive RMSE 7.3 mm); with 10 (or 5) the next
    recheck recovers it (3.6 mm), at about 12 % more perception time (5: 40 %)."""
    recheck_ratio: float = 0.7
    fit: FitConfig = field(default_factory=FitConfig)


@dataclass(frozen=True, eq=False)
class FrameObservation:
    """What every per-frame perception step sees."""

    index: int
    rgb: np.ndarray
    depth: np.ndarray
    points_world: np.ndarray
    """(H, W, 3) world points, NaN where depth is missing."""
    K: Intrinsics
    T_world_cam: np.ndarray
    table: TablePlane


@dataclass(frozen=True, eq=False)
class HandFrame:
    """One frame's hand result: the fitted state (None when not visible), the pixels that
    belong to the hand/arm (for excluding them from the objects) and a confidence in [0, 1]."""

    state: HandState | None
    mask: np.ndarray
    confidence: float
    n_pixels: int


def skin_mask(rgb: np.ndarray, points_world: np.ndarray, table: TablePlane, cfg: HandConfig) -> np.ndarray:
    """Pixels of skin colour above the table (H, W) bool."""
    from scipy import ndimage

    c = rgb.astype(np.float32)
    s = c.sum(axis=2)
    ok = s >= cfg.min_intensity
    ref = np.asarray(cfg.skin_rgb, np.float32)
    ref = ref / ref.sum()
    r = c[..., 0] / np.maximum(s, 1.0)
    g = c[..., 1] / np.maximum(s, 1.0)
    skin = ok & ((r - ref[0]) ** 2 + (g - ref[1]) ** 2 < cfg.chroma_tolerance**2)
    h = table.height(points_world.reshape(-1, 3)).reshape(s.shape)
    valid = np.isfinite(h)
    m = skin & valid & (np.where(valid, h, 0.0) > cfg.min_height_m)
    # pixels without depth next to such skin still count (edges, dropouts); elsewhere (e.g. a
    # skin-coloured wood table with dropouts) they do not
    m = m | (skin & ~valid & ndimage.binary_dilation(m, iterations=2))
    lab, n = ndimage.label(m)
    if n == 0:
        return m
    sizes = ndimage.sum(np.ones_like(lab), lab, index=np.arange(1, n + 1))
    keep = np.zeros(n + 1, bool)
    keep[1:] = sizes >= max(8, 0.1 * sizes.max())
    return keep[lab]


class HandEstimator(Protocol):
    """A hand backend: called once per frame, in order."""

    def step(self, obs: FrameObservation) -> HandFrame: ...


HAND_ESTIMATORS: Registry[Callable[..., HandEstimator]] = Registry("hand pose estimator")


def _model_mask(fitter: HandFitter, state: HandState, obs: FrameObservation, radius_m: float) -> np.ndarray:
    """Pixels whose point lies within ``radius_m`` of the fitted hand + forearm surface."""
    pw = obs.points_world
    valid = np.isfinite(pw[..., 0])
    ends = np.concatenate([state.keypoints, (state.T_world_wrist[:3, 3] + state.forearm_dir(fitter.side) * fitter.fa_len)[None]])
    lo = ends.min(0) - 0.05
    hi = ends.max(0) + 0.05
    box = valid & np.all((pw >= lo) & (pw <= hi), axis=-1)
    out = np.zeros(valid.shape, bool)
    if box.any():
        out[box] = fitter.sdf_state(pw[box], state) < radius_m
    return out


@HAND_ESTIMATORS.register("fit")
class FitHandEstimator:
    """Model fit to the segmented RGB-D observation, warm-started frame to frame."""

    def __init__(self, cfg: HandConfig, side: hh.HandSide, demo: object | None = None) -> None:
        self.cfg = cfg
        self.side = side
        self.fitter = HandFitter(side, hh.HandDimensions(), cfg.fit)
        self.prev: HandState | None = None
        self.prev2: HandState | None = None
        self.prev_centroid: np.ndarray | None = None
        self.missing = 0
        self.since_fresh = 0

    def _fresh(self, obs: FrameObservation, pts: np.ndarray, mask: np.ndarray, dist: np.ndarray, ob: object) -> HandState:
        fc = self.cfg.fit
        _, _, arm_dir, touches = arm_axis(mask, obs.points_world)
        cands = initial_states(pts, arm_dir, fc.init_rolls, self.side, self.fitter.dims, both_directions=not touches)
        coarse = self.fitter.observation(pts, mask, obs.depth, obs.K, obs.T_world_cam, dist, fc.init_points)
        fits = self.fitter.fit_rgbd(cands, coarse, fc.init_iterations, temporal=False, rigid_only=True, scale=fc.coarse_scale)
        fits = self.fitter.fit_rgbd(fits, coarse, 0, temporal=False)  # rank at the fine scale
        fits = sorted(fits, key=lambda s: s.loss)[: fc.init_keep]
        fits = self.fitter.fit_rgbd(fits, ob, fc.init_iterations, temporal=False)
        return min(fits, key=lambda s: s.loss)

    def step(self, obs: FrameObservation) -> HandFrame:
        from scipy import ndimage

        mask = skin_mask(obs.rgb, obs.points_world, obs.table, self.cfg)
        n_pix = int(mask.sum())
        valid_pts = mask & np.isfinite(obs.points_world[..., 0])
        if valid_pts.sum() < self.cfg.min_pixels:
            self.missing += 1
            if self.missing >= self.cfg.reinit_after_missing:
                self.prev = self.prev2 = None
            return HandFrame(None, mask, 0.0, n_pix)
        pts = obs.points_world[valid_pts]
        dist = ndimage.distance_transform_edt(~mask)
        ob = self.fitter.observation(pts, mask, obs.depth, obs.K, obs.T_world_cam, dist)
        centroid = pts.mean(0)
        if self.prev is not None:
            inits = [self.prev]
            if self.prev2 is not None:
                inits.append(_extrapolate(self.prev, self.prev.T_world_wrist[:3, 3] - self.prev2.T_world_wrist[:3, 3]))
            fc = self.cfg.fit
            coarse = self.fitter.fit_rgbd(inits, ob, fc.coarse_iterations, temporal=True, rigid_only=True, scale=fc.coarse_scale)
            start = min(coarse, key=lambda s: s.loss)
            state = self.fitter.fit_rgbd([start], ob, fc.iterations, temporal=True)[0]
            self.since_fresh += 1
            low = _score(state) < self.cfg.min_confidence and self.since_fresh >= self.cfg.reinit_every
            if low or self.since_fresh >= self.cfg.recheck_every:
                fresh = self._fresh(obs, pts, mask, dist, ob)
                self.since_fresh = 0
                a, b = self.fitter.fit_rgbd([state, fresh], ob, 0, temporal=False)
                if b.loss < a.loss * self.cfg.recheck_ratio:
                    state = fresh
        else:
            state = self._fresh(obs, pts, mask, dist, ob)
            self.since_fresh = 0
        conf = _score(state)
        if conf < self.cfg.min_confidence:
            self.missing += 1
            if self.missing >= self.cfg.reinit_after_missing:
                self.prev = self.prev2 = None
                self.prev_centroid = None
            return HandFrame(None, mask, conf, n_pix)
        self.missing = 0
        self.prev2, self.prev = self.prev, state
        self.prev_centroid = centroid
        full = mask | _model_mask(self.fitter, state, obs, self.cfg.model_mask_m)
        return HandFrame(state, full, conf, n_pix)


@HAND_ESTIMATORS.register("keypoints-file")
class KeypointsFileHandEstimator:
    """Hand keypoints from an external estimator (``hand_keypoints.npz``), fitted with the model."""

    def __init__(self, cfg: HandConfig, side: hh.HandSide, demo: object | None = None) -> None:
        hk = getattr(demo, "hand_keypoints", lambda: None)()
        if hk is None:
            path = getattr(demo, "path", "the demo directory")
            raise VilError(f"hand backend 'keypoints-file' needs {path}/hand_keypoints.npz (keypoints (N, 21, 3) "
                           "camera frame, MANO order; valid (N,)); it is missing. Use hand.backend=fit instead.",
                           stage="perception")
        self.cfg = cfg
        self.side = side
        self.kp_cam = hk.keypoints
        self.valid = hk.valid & np.isfinite(hk.keypoints).all(axis=(1, 2))
        self.fitter = HandFitter(side, hh.HandDimensions(), cfg.fit)
        self.prev: HandState | None = None

    def step(self, obs: FrameObservation) -> HandFrame:
        i = obs.index
        mask = skin_mask(obs.rgb, obs.points_world, obs.table, self.cfg)
        if i >= len(self.kp_cam) or not self.valid[i]:
            return HandFrame(None, mask, 0.0, int(mask.sum()))
        kp = self.kp_cam[i] @ obs.T_world_cam[:3, :3].T + obs.T_world_cam[:3, 3]
        if self.prev is None:
            T = hh.wrist_from_palm(hh.palm_frame_from_keypoints(kp, self.side), self.fitter.dims)
            init = HandState(T, hh.preshape("open"), np.zeros(2), kp)
        else:
            init = self.prev
        state = self.fitter.fit_keypoints(init, kp)
        self.prev = state
        conf = float(np.exp(-state.loss / 0.01))
        full = mask | _model_mask(self.fitter, state, obs, self.cfg.model_mask_m)
        return HandFrame(state, full, conf, int(mask.sum()))


def _score(s: HandState) -> float:
    """Confidence of a fit: share of hand points it explains times share of its visible
    silhouette that falls on the hand mask."""
    return float(np.clip(s.inlier_fraction, 0, 1) * np.clip(s.silhouette_fraction, 0, 1))


def _extrapolate(prev: HandState, shift: np.ndarray | None) -> HandState:
    """Warm start: the previous state moved by ``shift`` (clipped to 5 cm)."""
    if shift is None:
        return prev
    n = np.linalg.norm(shift)
    if n > 0.05:
        shift = shift * 0.05 / n
    T = prev.T_world_wrist.copy()
    T[:3, 3] = T[:3, 3] + shift
    return HandState(T, prev.joints.copy(), prev.forearm_angles.copy(), prev.keypoints + shift)


def arm_axis(mask: np.ndarray, points_world: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, bool]:
    """Both ends of the hand/arm points along their principal axis and the axis itself, oriented
    away from where the arm enters the image (its pixels on the image border) when it does.
    Returns (tip, tail, axis towards the tip, touches the border)."""
    H, W = mask.shape
    v, u = np.nonzero(mask & np.isfinite(points_world[..., 0]))
    P = points_world[v, u]
    c = P.mean(0)
    _, _, vt = np.linalg.svd(P - c, full_matrices=False)
    axis = vt[0]
    border = (u < 4) | (u >= W - 4) | (v < 4) | (v >= H - 4)
    touches = bool(border.sum() >= 3)
    if touches and (c - P[border].mean(0)) @ axis < 0:
        axis = -axis
    proj = (P - c) @ axis
    return c + axis * np.percentile(proj, 99), c + axis * np.percentile(proj, 1), axis, touches


def calibrate_skin(samples: list[tuple[np.ndarray, np.ndarray]], table: TablePlane, cfg: HandConfig,
                   broad_tolerance: float = 0.075) -> tuple[int, int, int] | None:
    """This video's skin colour: the median colour of the pixels above the table whose
    chromaticity is within ``broad_tolerance`` of the reference, over a few frames
    (``(rgb, points_world)`` pairs), leaving out pixels that are such candidates in most sampled
    frames (static skin-coloured things are objects, the hand moves). None when nothing is left."""
    broad = HandConfig(skin_rgb=cfg.skin_rgb, chroma_tolerance=broad_tolerance, min_intensity=cfg.min_intensity,
                       min_height_m=cfg.min_height_m)
    masks = [skin_mask(rgb, pw, table, broad) for rgb, pw in samples]
    if not masks:
        return None
    count = np.sum(masks, axis=0)
    static = count >= max(2, int(np.ceil(0.6 * len(masks)))) if len(masks) >= 3 else np.zeros_like(count, bool)
    cols = []
    for (rgb, _), m in zip(samples, masks):
        m = m & ~static
        if m.sum() >= cfg.min_pixels:
            c = rgb[m].astype(np.float64)
            cols.append(c / np.maximum(c.sum(1, keepdims=True), 1.0))
    if not cols or (len(masks) >= 3 and len(cols) < 2):
        return None  # a hand shows up, moving, in several frames
    chroma = np.median(np.concatenate(cols), axis=0)
    rgb = chroma / chroma.max() * 230.0
    return (int(rgb[0]), int(rgb[1]), int(rgb[2]))
