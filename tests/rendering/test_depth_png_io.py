"""16-bit depth PNG round trip and its error messages."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from vil_app.errors import VilError
from vil_app.rendering.depth_io import load_depth_png, save_depth_png


@pytest.mark.parametrize("depth_scale", [1000.0, 4000.0])
def test_round_trip_within_one_unit(tmp_path: Path, depth_scale: float) -> None:
    rng = np.random.default_rng(0)
    depth = rng.uniform(0.2, 65535 / depth_scale - 0.01, (48, 64)).astype(np.float32)
    depth[rng.random(depth.shape) < 0.1] = 0.0
    path = tmp_path / "d.png"
    save_depth_png(path, depth, depth_scale)
    with Image.open(path) as im:
        assert im.mode.startswith("I;16")
    back = load_depth_png(path, depth_scale)
    assert back.dtype == np.float32 and back.shape == depth.shape
    assert np.abs(back - depth).max() <= 0.5 / depth_scale + 1e-6
    np.testing.assert_array_equal(back == 0, depth == 0)
    assert not list(tmp_path.glob(".d.png*"))  # the atomic write left no temporary file


def test_errors(tmp_path: Path) -> None:
    with pytest.raises(VilError, match="does not fit"):
        save_depth_png(tmp_path / "far.png", np.full((4, 4), 70.0), 1000.0)
    with pytest.raises(VilError, match="depth_scale"):
        save_depth_png(tmp_path / "x.png", np.ones((4, 4)), 0.0)
    with pytest.raises(VilError, match="does not exist"):
        load_depth_png(tmp_path / "missing.png", 1000.0)
    Image.fromarray(np.zeros((4, 4, 3), np.uint8)).save(tmp_path / "rgb.png")
    with pytest.raises(VilError, match="16-bit"):
        load_depth_png(tmp_path / "rgb.png", 1000.0)
    Image.fromarray(np.zeros((4, 4), np.uint8)).save(tmp_path / "gray8.png")
    with pytest.raises(VilError, match="16-bit"):
        load_depth_png(tmp_path / "gray8.png", 1000.0)
    (tmp_path / "junk.png").write_bytes(b"not a png")
    with pytest.raises(VilError, match="cannot read"):
        load_depth_png(tmp_path / "junk.png", 1000.0)
