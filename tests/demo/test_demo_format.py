"""Demo directory format: strict loading, every validation error with its message, lazy frames."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest
import yaml
from PIL import Image

from vil_app.demo.format import (
    CameraSpec,
    TaskSpec,
    load_demo,
    validate_demo,
    write_camera,
    write_frame,
    write_task,
)
from vil_app.errors import VilError
from vil_app.rendering.camera import Intrinsics, look_at

W, H, N = 40, 36, 4


def _make_demo(root: Path) -> Path:
    rng = np.random.default_rng(0)
    K = Intrinsics.azure_kinect_nfov_binned().scaled(W / 320)
    write_task(root, TaskSpec(task="pour_mug", kind="pour", source_category="mug", target_category="bowl", fps=15.0, hand="right"))
    write_camera(root, CameraSpec.from_intrinsics(K, 1000.0, look_at(np.array([-0.6, 0.0, 0.8]), np.zeros(3))))
    for i in range(N):
        rgb = rng.integers(0, 255, (H, W, 3), dtype=np.uint8)
        depth = rng.uniform(0.6, 1.2, (H, W)).astype(np.float32)
        write_frame(root, i, rgb, depth, 1000.0, rgb_format="png")
    return root


@pytest.fixture()
def demo_dir(tmp_path: Path) -> Path:
    return _make_demo(tmp_path / "demo")


def _messages(path: Path) -> str:
    return "\n".join(str(p) for p in validate_demo(path))


def _expect(path: Path, fragment: str) -> None:
    msgs = _messages(path)
    assert fragment in msgs, msgs
    with pytest.raises(VilError) as e:
        load_demo(path)
    assert fragment in str(e.value)


def test_valid_demo_round_trip(demo_dir: Path) -> None:
    assert validate_demo(demo_dir) == []
    demo = load_demo(demo_dir)
    assert len(demo) == N and demo.task.kind == "pour" and demo.task.hand == "right"
    assert demo.intrinsics.width == W and demo.camera.depth_scale == 1000.0
    f = demo.frame(2)
    assert f.rgb.shape == (H, W, 3) and f.rgb.dtype == np.uint8
    assert f.depth.dtype == np.float32 and 0.59 < f.depth.min() and f.depth.max() < 1.21
    assert f.time_s == pytest.approx(2 / 15)
    assert [fr.index for fr in demo] == list(range(N))
    assert demo.hand_keypoints() is None and demo.mask(0) is None
    with pytest.raises(VilError, match="does not exist"):
        demo.frame(N)


def test_frames_are_lazy(demo_dir: Path) -> None:
    demo = load_demo(demo_dir)
    # corrupting a frame after opening only fails when that frame is decoded
    data = (demo_dir / "rgb" / "000003.png").read_bytes()
    (demo_dir / "rgb" / "000003.png").write_bytes(data[: len(data) // 3])
    demo.frame(0)
    with pytest.raises(VilError, match="cannot read colour frame"):
        demo.frame(3)


@pytest.mark.parametrize("name", ["task.yaml", "camera.yaml"])
def test_missing_yaml(demo_dir: Path, name: str) -> None:
    (demo_dir / name).unlink()
    _expect(demo_dir, f"{name}: missing")


def test_unknown_key_and_wrong_types(demo_dir: Path) -> None:
    d = yaml.safe_load((demo_dir / "task.yaml").read_text())
    d["colour"] = "red"
    d["fps"] = "fast"
    (demo_dir / "task.yaml").write_text(yaml.safe_dump(d))
    _expect(demo_dir, "unknown key(s) colour")
    assert "fps must be a number" in _messages(demo_dir)
    d = yaml.safe_load((demo_dir / "camera.yaml").read_text())
    d["width"] = 40.5
    d["T_world_cam"] = [[1, 0], [0, 1]]
    del d["fx"]
    (demo_dir / "camera.yaml").write_text(yaml.safe_dump(d))
    msgs = _messages(demo_dir)
    assert "width must be an integer" in msgs and "T_world_cam must be a 4x4" in msgs and "missing required key 'fx'" in msgs


def test_kind_and_non_rigid_pose(demo_dir: Path) -> None:
    d = yaml.safe_load((demo_dir / "task.yaml").read_text())
    d["kind"] = "stack"
    (demo_dir / "task.yaml").write_text(yaml.safe_dump(d))
    _expect(demo_dir, "kind must be one of pour, place")
    c = yaml.safe_load((demo_dir / "camera.yaml").read_text())
    c["T_world_cam"][0][0] = 2.0
    (demo_dir / "camera.yaml").write_text(yaml.safe_dump(c))
    assert "rigid transform" in _messages(demo_dir)


def test_frame_count_mismatch(demo_dir: Path) -> None:
    (demo_dir / "depth" / f"{N - 1:06d}.png").unlink()
    _expect(demo_dir, f"has {N - 1} frames but rgb/ has {N}")


def test_size_mismatch(demo_dir: Path) -> None:
    Image.fromarray(np.zeros((H, W + 2), dtype=np.uint16)).save(demo_dir / "depth" / "000001.png")
    _expect(demo_dir, f"depth/000001.png: is {W + 2}x{H} but camera.yaml says {W}x{H}")


def test_wrong_depth_dtype(demo_dir: Path) -> None:
    Image.fromarray(np.zeros((H, W), dtype=np.uint8)).save(demo_dir / "depth" / "000002.png")
    _expect(demo_dir, "depth/000002.png: has image mode L; expected 16-bit")


def test_empty_folder(demo_dir: Path) -> None:
    shutil.rmtree(demo_dir / "rgb")
    (demo_dir / "rgb").mkdir()
    _expect(demo_dir, "rgb/: is empty")


def test_unreadable_image(demo_dir: Path) -> None:
    (demo_dir / "rgb" / "000001.png").write_bytes(b"not an image")
    _expect(demo_dir, "rgb/000001.png: unreadable image")
    # truncated data passes the header check but not the full decode of validate_demo
    data = (demo_dir / "depth" / "000000.png").read_bytes()
    (demo_dir / "depth" / "000000.png").write_bytes(data[:80])
    assert "depth/000000.png: unreadable image" in _messages(demo_dir)


def test_non_contiguous_and_non_monotonic_names(demo_dir: Path) -> None:
    for sub in ("rgb", "depth"):
        (demo_dir / sub / "000002.png").rename(demo_dir / sub / "000007.png")
    _expect(demo_dir, "frame numbers are not contiguous")
    for sub in ("rgb", "depth"):
        (demo_dir / sub / "000007.png").rename(demo_dir / sub / "2.png")
    _expect(demo_dir, "not zero-padded to one width")
    (demo_dir / "rgb" / "frame_a.png").write_bytes(b"")
    assert "unexpected file name(s) frame_a.png" in _messages(demo_dir)


def test_not_a_directory(tmp_path: Path) -> None:
    with pytest.raises(VilError, match="is not a directory"):
        load_demo(tmp_path / "nothing")


def test_optional_inputs(demo_dir: Path) -> None:
    kp = np.random.default_rng(0).normal(size=(N, 21, 3))
    np.savez(demo_dir / "hand_keypoints.npz", keypoints=kp, valid=np.ones(N, dtype=bool))
    (demo_dir / "masks").mkdir()
    for i in range(N):
        Image.fromarray(np.full((H, W), i, dtype=np.uint8)).save(demo_dir / "masks" / f"{i:06d}.png")
    demo = load_demo(demo_dir)
    hk = demo.hand_keypoints()
    assert hk is not None and hk.keypoints.shape == (N, 21, 3) and hk.valid.all()
    m = demo.mask(3)
    assert m is not None and m.dtype == np.int32 and int(m[0, 0]) == 3
    np.savez(demo_dir / "hand_keypoints.npz", keypoints=kp[:2])
    _expect(demo_dir, f"keypoints has shape (2, 21, 3); expected ({N}, 21, 3)")
