"""The transport's time is shared out by step length, so the hand moves at a steady speed
through the primitive's unevenly spaced waypoints."""

from __future__ import annotations

import numpy as np
import pytest

from vil_app.config import load_config
from vil_app.geometry.se3 import make_T, rotvec_to_matrix
from vil_app.pipeline.execute import ExecuteConfig, transport_durations


def test_durations_follow_the_step_lengths() -> None:
    cfg = load_config(ExecuteConfig, None, ["transport_seconds=3.0"])
    start = np.eye(4)
    # 3 cm, 1 cm, a 0.2 rad turn in place (2 cm at 0.1 m/rad), and a step that does not move
    poses = [make_T(t=[0.03, 0, 0]), make_T(t=[0.04, 0, 0]), make_T(rotvec_to_matrix([0, 0, 0.2]), [0.04, 0, 0]),
             make_T(rotvec_to_matrix([0, 0, 0.2]), [0.04, 0, 0])]
    d = np.array(transport_durations(start, poses, cfg))
    assert d.sum() == pytest.approx(3.0)
    assert d[0] / d[1] == pytest.approx(3.0, rel=1e-6) and d[2] / d[1] == pytest.approx(2.0, rel=1e-6)
    assert d[3] > 0.0  # the step in place keeps a little time (the tracker needs positive durations)
    uniform = transport_durations(start, poses, load_config(ExecuteConfig, None, ["transport_timing=uniform"]))
    assert uniform == [pytest.approx(ExecuteConfig().transport_seconds / 4)] * 4
    with pytest.raises(Exception, match="transport_timing"):
        load_config(ExecuteConfig, None, ["transport_timing=fast"])
