"""Bad demos stop with a clear message (which problem, which frames), non-zero exit, no output."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
from PIL import Image
from typer.testing import CliRunner

from vil_app.cli import app
from vil_app.demo.ground_truth import GT_DIR


def _copy(src: Path, dst: Path, frames: int | None = None) -> Path:
    shutil.copytree(src, dst, ignore=shutil.ignore_patterns(GT_DIR) if frames is not None else None)
    if frames is not None:
        for sub in ("rgb", "depth"):
            for p in sorted((dst / sub).iterdir())[frames:]:
                p.unlink()
    return dst


def _run(demo: Path, out: Path) -> tuple[int, str]:
    res = CliRunner().invoke(app, ["perceive", str(demo), "--out", str(out), "--no-rrd"])
    msg = str(res.exception) if res.exception is not None else res.output
    return res.exit_code, msg


def test_depth_missing_in_most_frames(small_demo: Path, tmp_path: Path) -> None:
    d = _copy(small_demo, tmp_path / "demo")
    files = sorted((d / "depth").iterdir())
    for p in files[: int(len(files) * 0.7)]:
        a = np.asarray(Image.open(p))
        Image.fromarray(np.zeros_like(a)).save(p)
    code, msg = _run(d, tmp_path / "out")
    assert code != 0 and "depth is missing" in msg and "frames 0-" in msg
    assert not (tmp_path / "out").exists()


def test_no_hand(small_demo: Path, tmp_path: Path) -> None:
    d = _copy(small_demo, tmp_path / "demo", frames=10)  # objects at rest, the hand painted out
    from scipy import ndimage

    seg = np.load(small_demo / GT_DIR / "seg.npz")["seg"]
    for i, p in enumerate(sorted((d / "rgb").iterdir())):
        a = np.asarray(Image.open(p)).copy()
        a[ndimage.binary_dilation(seg[i] == 4, iterations=2)] = (90, 90, 95)  # no skin in the video
        Image.fromarray(a).save(p)
    code, msg = _run(d, tmp_path / "out")
    assert code != 0 and "no hand found" in msg and "frames" in msg
    assert not (tmp_path / "out").exists()


def test_only_one_object(small_demo: Path, tmp_path: Path) -> None:
    d = _copy(small_demo, tmp_path / "demo")
    seg = np.load(small_demo / GT_DIR / "seg.npz")["seg"]
    for i, p in enumerate(sorted((d / "depth").iterdir())):
        a = np.asarray(Image.open(p)).copy()
        a[seg[i] == 3] = 0  # the target vanishes from the depth image
        Image.fromarray(a).save(p)
    code, msg = _run(d, tmp_path / "out")
    assert code != 0 and "found 1 object(s)" in msg and "frames 0-" in msg
    assert not (tmp_path / "out").exists()


def test_hand_never_touches(small_demo: Path, tmp_path: Path) -> None:
    d = _copy(small_demo, tmp_path / "demo", frames=8)  # rest and the start of the reach only
    code, msg = _run(d, tmp_path / "out")
    assert code != 0 and ("never comes within" in msg or "never grasps" in msg) and "frame" in msg
    assert not (tmp_path / "out").exists()
