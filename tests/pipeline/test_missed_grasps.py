"""A second grasp attempt after a miss: the candidates near the missed grasp (in the source's
frame, which the new view gives afresh) are tried last, the others keep their order."""

from __future__ import annotations

import numpy as np

from vil_app.geometry.se3 import make_T, rotvec_to_matrix
from vil_app.pipeline.execute import _after_missed
from vil_app.pipeline.trial_results import Candidates


def _candidates(T_world_canon: np.ndarray, T_canon: list[np.ndarray]) -> Candidates:
    T = np.stack([T_world_canon @ G for G in T_canon])
    n = len(T)
    return Candidates(T_world_canon, T, np.repeat(np.eye(4)[None], n, axis=0), False, np.zeros(n),
                      np.ones(n, dtype=bool), np.linspace(0.9, 0.5, n), np.arange(n))


def test_grasps_near_a_missed_one_go_last() -> None:
    down = rotvec_to_matrix(np.array([np.pi, 0.0, 0.0]))  # approach -z of the source
    side = rotvec_to_matrix(np.array([0.0, np.pi / 2, 0.0]))  # approach +x
    grasps = [make_T(down, [0.0, 0.0, 0.12]), make_T(down, [0.01, 0.0, 0.12]), make_T(side, [0.0, 0.0, 0.12]),
              make_T(down, [0.0, 0.06, 0.12])]
    T_world_canon = make_T(rotvec_to_matrix(np.array([0.0, 0.0, 0.7])), [0.5, -0.2, 0.8])
    cands = _candidates(T_world_canon, grasps)
    missed = [make_T(down, [0.005, 0.0, 0.121])]  # where grasp 0 was, as the first attempt's frame put it
    out = _after_missed(cands, missed, 0.03)
    # 0 and 1 are within 3 cm with the same approach; 2 approaches from the side, 3 is 6 cm away
    assert out.order.tolist() == [2, 3, 0, 1]
    assert _after_missed(cands, [], 0.03) is cands
