"""Depth images on disk: 16-bit single-channel PNG, ``value = round(depth_m * depth_scale)``,
0 = invalid (the demo format's ``depth/NNNNNN.png``; e.g. ``depth_scale = 1000`` is millimetres)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from PIL import Image

from vil_app.errors import VilError
from vil_app.io import atomic_path


def depth_to_uint16(depth_m: np.ndarray, depth_scale: float) -> np.ndarray:
    """Metres (0 = invalid) to uint16 units; values beyond the uint16 range are an error."""
    if depth_scale <= 0:
        raise VilError(f"depth_scale must be > 0 (depth units per metre), got {depth_scale}")
    d = np.asarray(depth_m, dtype=np.float64)
    if d.ndim != 2:
        raise VilError(f"a depth image must be 2-D (H, W), got shape {d.shape}")
    d = np.where(np.isfinite(d) & (d > 0), d, 0.0)
    units = np.rint(d * depth_scale)
    if units.max(initial=0) > 65535:
        raise VilError(
            f"depth {d.max():.3f} m does not fit 16 bits at depth_scale {depth_scale}; "
            "use a smaller depth_scale"
        )
    return units.astype(np.uint16)


def save_depth_png(path: str | Path, depth_m: np.ndarray, depth_scale: float) -> None:
    """Write ``depth_m`` (float metres, 0 = invalid) as a 16-bit PNG, atomically."""
    units = depth_to_uint16(depth_m, depth_scale)
    path = Path(path)
    with atomic_path(path) as tmp:
        Image.fromarray(units).save(tmp, format="PNG")


def load_depth_png(path: str | Path, depth_scale: float) -> np.ndarray:
    """Read a 16-bit depth PNG as float32 metres (0 = invalid)."""
    path = Path(path)
    if not path.is_file():
        raise VilError(f"depth image {path} does not exist")
    try:
        with Image.open(path) as im:
            arr = np.asarray(im)
    except OSError as e:
        raise VilError(f"cannot read depth image {path}: {e}") from e
    if arr.ndim != 2 or arr.dtype not in (np.uint16, np.int32, np.uint8):
        raise VilError(
            f"depth image {path} must be a single-channel 16-bit PNG, got dtype {arr.dtype} shape {arr.shape}"
        )
    if arr.dtype != np.uint16:
        raise VilError(
            f"depth image {path} has dtype {arr.dtype}; the demo format needs 16-bit depth"
        )
    return (arr.astype(np.float32) / np.float32(depth_scale)).astype(np.float32)
