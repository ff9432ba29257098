"""Depth sensor noise in the style of a time-of-flight Azure Kinect (NFOV mode).

The model, applied to a perfect depth image (metres, 0 = invalid):

* axial noise: Gaussian with ``sigma(z, theta) = a + b z^2 + c theta^2 / (pi/2 - theta)^2``
  (z depth, theta the angle between the surface normal and the viewing ray; the form of the
  angle term follows Nguyen et al. 2012, the constants are tuned to the ~1-2 mm at 1 m that the
  Azure Kinect shows);
* optional lateral jitter: a pixel takes the depth of a neighbour drawn from a Gaussian offset;
* invalid pixels at grazing angles (probability ramping to 1 at ``max_incidence_deg``);
* depth edges (a jump larger than ``edge_threshold_m`` to a 4-neighbour, including a jump to
  nothing): invalid with ``edge_invalid_prob``, otherwise optionally a *flying pixel* placed at a
  random depth between the two sides;
* random dropout; the sensor's working range; quantisation to the sensor's 1 mm steps.

Everything random comes from the ``numpy.random.Generator`` passed in, so a seed fixes the noise.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from vil_app.rendering.camera import Intrinsics


@dataclass(frozen=True)
class DepthNoise:
    """Parameters of the depth noise model (defaults: Azure Kinect NFOV-like)."""

    axial_base_m: float = 0.0005
    """Constant part ``a`` of the axial standard deviation."""
    axial_quadratic_m: float = 0.0012
    """``b``: axial std grows as ``b * z^2`` (z in metres): 1.7 mm at 1 m, 5.3 mm at 2 m."""
    axial_angle_m: float = 0.0002
    """``c``: extra axial std at oblique incidence, ``c * theta^2 / (pi/2 - theta)^2``."""
    lateral_sigma_px: float = 0.0
    """Std (pixels) of the lateral jitter; 0 turns it off."""
    max_incidence_deg: float = 80.0
    """Pixels seen at or beyond this angle between normal and ray are always invalid."""
    grazing_ramp_deg: float = 10.0
    """Below ``max_incidence_deg`` the invalid probability ramps up linearly over this range."""
    edge_threshold_m: float = 0.03
    """A depth jump to a 4-neighbour above this marks an edge pixel (both sides)."""
    edge_invalid_prob: float = 0.5
    """Probability that an edge pixel is invalid."""
    flying_pixel_prob: float = 0.0
    """Probability that a surviving edge pixel becomes a flying pixel between fore- and background."""
    dropout_prob: float = 0.002
    """Probability of a random invalid pixel anywhere."""
    min_range_m: float = 0.5
    """Closest valid depth (NFOV unbinned: 0.5 m)."""
    max_range_m: float = 3.86
    """Farthest valid depth (NFOV unbinned: 3.86 m)."""
    quantization_m: float = 0.001
    """Depth step of the sensor output; 0 turns quantisation off."""

    def axial_sigma(self, z: np.ndarray, theta: np.ndarray | float = 0.0) -> np.ndarray:
        """Axial standard deviation (metres) at depth ``z`` and incidence angle ``theta`` (rad)."""
        theta = np.minimum(np.asarray(theta, dtype=np.float32), np.float32(np.pi / 2 - 1e-3))
        ang = theta**2 / (np.float32(np.pi / 2) - theta) ** 2
        return (
            self.axial_base_m + self.axial_quadratic_m * np.square(z) + self.axial_angle_m * ang
        ).astype(np.float32)


def _edge_pixels(depth: np.ndarray, threshold: float) -> tuple[np.ndarray, np.ndarray]:
    """Edge mask (valid pixels with a jump to a 4-neighbour) and the farthest neighbour depth."""
    h, w = depth.shape
    far = depth.copy()
    edge = np.zeros((h, w), dtype=bool)
    valid = depth > 0
    # Horizontal and vertical neighbour pairs; a missing neighbour (depth 0) counts as a jump.
    for a, b in (
        ((slice(None), slice(1, None)), (slice(None), slice(None, -1))),
        ((slice(1, None), slice(None)), (slice(None, -1), slice(None))),
    ):
        da, db = depth[a], depth[b]
        jump = (np.abs(da - db) > threshold) | ((da > 0) != (db > 0))
        edge[a] |= jump
        edge[b] |= jump
        np.maximum(far[a], np.where(jump, db, 0.0), out=far[a])
        np.maximum(far[b], np.where(jump, da, 0.0), out=far[b])
    return edge & valid, far


def apply_depth_noise(
    depth: np.ndarray,
    normals_cam: np.ndarray | None,
    intrinsics: Intrinsics,
    cfg: DepthNoise,
    rng: np.random.Generator,
    cos_incidence: np.ndarray | None = None,
) -> np.ndarray:
    """A noisy copy of a perfect ``depth`` image (float32 metres, 0 = invalid).

    The incidence angle comes from ``normals_cam`` (H, W, 3; unit surface normals in the camera
    frame) or directly from ``cos_incidence`` (H, W; cosine between normal and viewing ray, as
    the renderer computes it); with neither, the incidence-angle effects are skipped.
    """
    depth = np.asarray(depth, dtype=np.float32)
    h, w = depth.shape
    cos_img: np.ndarray | None = None
    if cos_incidence is not None:
        cos_img = np.asarray(cos_incidence, dtype=np.float32)
    elif normals_cam is not None:
        u = (np.arange(w, dtype=np.float32) - np.float32(intrinsics.cx)) / np.float32(intrinsics.fx)
        v = (np.arange(h, dtype=np.float32) - np.float32(intrinsics.cy)) / np.float32(intrinsics.fy)
        inv_norm = 1.0 / np.sqrt(u[None, :] ** 2 + v[:, None] ** 2 + 1.0)
        cos_img = -(
            normals_cam[..., 0] * u[None, :]
            + normals_cam[..., 1] * v[:, None]
            + normals_cam[..., 2]
        )
        cos_img *= inv_norm

    src = depth
    if cfg.lateral_sigma_px > 0:
        # Each pixel reads the depth (and incidence) of a neighbour at a Gaussian offset.
        du = np.rint(rng.standard_normal((h, w), dtype=np.float32) * cfg.lateral_sigma_px)
        dv = np.rint(rng.standard_normal((h, w), dtype=np.float32) * cfg.lateral_sigma_px)
        uu = np.clip(np.arange(w)[None, :] + du.astype(np.intp), 0, w - 1)
        vv = np.clip(np.arange(h)[:, None] + dv.astype(np.intp), 0, h - 1)
        src = depth[vv, uu]
        if cos_img is not None:
            cos_img = cos_img[vv, uu]

    # Everything below works on the valid pixels only (often half of the image is background).
    flat = src.reshape(-1)
    vidx = np.flatnonzero(flat > 0)
    n = len(vidx)
    z = flat[vidx]
    if cos_img is not None:
        theta = np.arccos(np.clip(cos_img.reshape(-1)[vidx], 0.0, 1.0))
    else:
        theta = np.zeros(n, dtype=np.float32)
    zn = z + cfg.axial_sigma(z, theta) * rng.standard_normal(n, dtype=np.float32)

    bad = np.zeros(n, dtype=bool)
    if cos_img is not None and cfg.max_incidence_deg < 90.0:
        t_max = np.float32(np.radians(cfg.max_incidence_deg))
        ramp = np.float32(np.radians(max(cfg.grazing_ramp_deg, 1e-6)))
        p_graze = np.clip((theta - (t_max - ramp)) / ramp, 0.0, 1.0)
        bad |= rng.random(n, dtype=np.float32) < p_graze
    if cfg.edge_invalid_prob > 0 or cfg.flying_pixel_prob > 0:
        edge_img, far_img = _edge_pixels(src, cfg.edge_threshold_m)
        e = np.flatnonzero(edge_img.reshape(-1)[vidx])  # positions (into vidx) of edge pixels
        bad[e] |= rng.random(len(e), dtype=np.float32) < cfg.edge_invalid_prob
        if cfg.flying_pixel_prob > 0:
            far = far_img.reshape(-1)[vidx[e]]
            fly = (
                (~bad[e])
                & (far > z[e])
                & (rng.random(len(e), dtype=np.float32) < cfg.flying_pixel_prob)
            )
            alpha = rng.random(len(e), dtype=np.float32)
            zn[e] = np.where(fly, zn[e] + alpha * (far - z[e]), zn[e])
    if cfg.dropout_prob > 0:
        bad |= rng.random(n, dtype=np.float32) < cfg.dropout_prob
    if cfg.quantization_m > 0:
        q = np.float32(cfg.quantization_m)
        zn = np.rint(zn / q) * q
    bad |= (zn < cfg.min_range_m) | (zn > cfg.max_range_m)
    out = np.zeros(h * w, dtype=np.float32)
    keep = ~bad
    out[vidx[keep]] = zn[keep]
    return out.reshape(h, w)
