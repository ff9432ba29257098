"""The occupancy threshold of reconstructions, calibrated on a model's validation instances."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest
import trimesh

from vil_app.errors import VilError
from vil_app.mimo.calibrate import CalibrationConfig, calibrate_threshold, calibrate_weights
from vil_app.mimo.field import MiseConfig, load_field_file, weights_path

SMALL = CalibrationConfig(views=1, queries=4000)


def test_the_chosen_threshold_is_the_best_of_those_tried() -> None:
    f = load_field_file(weights_path("mug", "mimo4"))
    cal = calibrate_threshold(f, n_instances=240, n_val=2, cfg=SMALL)
    assert cal.instances == (238, 239)  # the held-out end of the train split, never trained on
    assert set(cal.iou) == {float(t) for t in SMALL.thresholds}
    assert cal.iou[cal.threshold] == max(cal.iou.values())
    assert all(0.0 <= v <= 1.0 for v in cal.iou.values()) and cal.iou[cal.threshold] > 0.1
    with pytest.raises(VilError, match="no validation instances"):
        calibrate_threshold(f, n_instances=240, n_val=0, cfg=SMALL)


def test_written_threshold_is_what_reconstruction_uses(tmp_path: Path) -> None:
    src = weights_path("bottle", "mimo4")
    path = tmp_path / src.name
    shutil.copy(src, path)
    shutil.copy(src.with_suffix(".md"), path.with_suffix(".md"))
    cal = calibrate_weights(path, SMALL, write=True)
    f = load_field_file(path)
    assert f.threshold == cal.threshold
    assert "Occupancy threshold" in path.with_suffix(".md").read_text()
    # MiseConfig(threshold=None) reconstructs at the model's threshold; an explicit one overrides it
    pts = np.asarray(trimesh.creation.cylinder(radius=0.035, height=0.2).sample(600, seed=0)) + [0.5, 0.0, 0.2]
    default = f.reconstruct(pts)
    same = f.reconstruct(pts, MiseConfig(threshold=cal.threshold))
    other = f.reconstruct(pts, MiseConfig(threshold=0.9 if cal.threshold < 0.6 else 0.2))
    assert np.allclose(default.vertices, same.vertices)
    assert abs(other.volume - default.volume) > 1e-3 * default.volume


def test_reconstruct_command_uses_the_calibrated_threshold_unless_told(tmp_path: Path) -> None:
    import subprocess
    import sys

    pts = np.asarray(trimesh.creation.cylinder(radius=0.035, height=0.2).sample(600, seed=1)) + [0.5, 0.0, 0.2]
    np.save(tmp_path / "cloud.npy", pts)
    f = load_field_file(weights_path("bottle", "mimo4"))

    def run(*extra: str) -> subprocess.CompletedProcess[str]:
        return subprocess.run([sys.executable, "-m", "vil_app.cli", "mimo", "reconstruct", str(tmp_path / "cloud.npy"),
                               "--category", "bottle", "--out", str(tmp_path / "m.ply"), *extra],
                              check=False, capture_output=True, text=True, timeout=180)

    r = run()
    assert r.returncode == 0, r.stderr
    assert f"occupancy threshold {f.threshold:.2f}" in r.stdout
    assert trimesh.load(tmp_path / "m.ply").is_watertight
    bad = run("--threshold", "1.5")
    assert bad.returncode != 0 and "--threshold must be an occupancy probability" in bad.stderr
    assert "Traceback" not in bad.stderr
