import numpy as np
import pytest

from vil_app.errors import VilError
from vil_app.geometry.se3 import (
    apply_T,
    invert_T,
    make_T,
    matrix_to_quat_wxyz,
    quat_wxyz_to_matrix,
    random_rotation,
    rotation_angle_deg,
)
from vil_app.io import atomic_dir, atomic_write_text
from vil_app.registry import Registry


def test_registry_lists_known_names() -> None:
    reg: Registry[int] = Registry("thing")
    reg.add("one", 1)
    assert reg.get("one") == 1
    with pytest.raises(VilError, match="unknown thing 'two'; known: one"):
        reg.get("two")
    with pytest.raises(ValueError):
        reg.add("one", 2)


def test_se3_inverse_and_quaternions() -> None:
    rng = np.random.default_rng(0)
    R = random_rotation(rng, 5)
    T = np.stack([make_T(r, rng.normal(size=3)) for r in R])
    assert np.allclose(T @ invert_T(T), np.eye(4), atol=1e-12)
    q = matrix_to_quat_wxyz(R)
    assert np.allclose(quat_wxyz_to_matrix(q), R, atol=1e-12)
    # wxyz: identity is (1, 0, 0, 0)
    assert np.allclose(matrix_to_quat_wxyz(np.eye(3)), [1, 0, 0, 0])
    p = rng.normal(size=(7, 3))
    assert np.allclose(apply_T(invert_T(T[0]), apply_T(T[0], p)), p)
    assert rotation_angle_deg(np.eye(3), R[0] @ R[0].T) == pytest.approx(0.0, abs=1e-6)


def test_atomic_dir_keeps_old_on_failure(tmp_path) -> None:
    target = tmp_path / "skill"
    with atomic_dir(target) as d:
        (d / "a.txt").write_text("first")
    assert (target / "a.txt").read_text() == "first"
    with pytest.raises(RuntimeError):
        with atomic_dir(target) as d:
            (d / "a.txt").write_text("second")
            raise RuntimeError("interrupted")
    assert (target / "a.txt").read_text() == "first"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["skill"]
    atomic_write_text(tmp_path / "x.txt", "hi")
    assert (tmp_path / "x.txt").read_text() == "hi"


def test_atomic_files_get_normal_permissions(tmp_path) -> None:
    import os
    import stat

    atomic_write_text(tmp_path / "p.txt", "x")
    mode = stat.S_IMODE(os.stat(tmp_path / "p.txt").st_mode)
    umask = os.umask(0)
    os.umask(umask)
    assert mode == 0o666 & ~umask
