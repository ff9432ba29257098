"""``vil-app bench frames --quick``: canonical mug frames found on two unseen resting mugs from
one noisy view, with the shipped weights and the default scoring."""

from __future__ import annotations

import numpy as np
import pytest

from vil_app.bench import get_suite
from vil_app.bench.frames import VARIANTS, frame_error
from vil_app.geometry.se3 import make_T, rotvec_to_matrix


def test_frame_error_respects_symmetry() -> None:
    T = make_T(rotvec_to_matrix(np.radians(90.0) * np.array([0.0, 0.0, 1.0])), [0.01, 0.0, 0.0])
    assert frame_error(T, np.eye(4), "axis") == pytest.approx((0.0, 0.01), abs=1e-6)
    assert frame_error(T, np.eye(4), "none")[0] == pytest.approx(90.0, abs=1e-6)
    half = make_T(rotvec_to_matrix(np.pi * np.array([0.0, 0.0, 1.0])))
    assert frame_error(half, np.eye(4), "half_turn")[0] == pytest.approx(0.0, abs=1e-6)


@pytest.mark.slow
def test_bench_frames_quick(tmp_path) -> None:
    res = get_suite("frames").run(out_dir=tmp_path, quick=True, seed=0)
    mug = res["categories"]["mug"]
    assert list(mug) == list(VARIANTS)[:1]  # the ablations run without --quick only
    default = mug[next(iter(VARIANTS))]
    assert len(default["errors"]) == 2
    assert default["median_rotation_deg"] < 30.0 and default["median_xy_mm"] < 20.0
