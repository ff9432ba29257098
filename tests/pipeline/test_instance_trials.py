"""Learn's instance trials: which grasps the GMM is fitted to, from their rates across instances."""

from __future__ import annotations

import numpy as np

from vil_app.pipeline.instance_trials import InstanceTrials, keep_robust


def test_keep_robust_takes_the_grasps_that_held_widely() -> None:
    rate = np.array([0.25, 1.0, 0.75, 0.5, 0.75])
    assert keep_robust(rate, 0.75, 2).tolist() == [False, True, True, False, True]


def test_keep_robust_keeps_the_best_where_too_few_reach_the_rate() -> None:
    rate = np.array([0.25, 0.5, 0.0, 0.5, 1.0])
    # one reaches 0.75; the 3 best are kept, the earlier of the two at 0.5 first
    assert keep_robust(rate, 0.75, 3).tolist() == [False, True, False, True, True]
    assert keep_robust(rate, 0.75, 2).tolist() == [False, True, False, False, True]
    assert keep_robust(rate[:2], 0.75, 6).all()


def test_instance_trials_round_trip(tmp_path) -> None:
    s = np.array([[True, False, True], [False, False, False]])
    InstanceTrials(s, ("a", "b", "c")).save(tmp_path)
    back = InstanceTrials.load(tmp_path)
    assert (back.success == s).all() and back.instances == ("a", "b", "c")
    assert np.allclose(back.rate, [2 / 3, 0.0])


def test_bad_instance_settings_are_refused() -> None:
    import pytest

    from vil_app.config import load_config
    from vil_app.errors import VilError
    from vil_app.pipeline.learn_config import LearnConfig

    for bad in ("gmm.instance_trials=-1", "gmm.instance_min_rate=1.5", "gmm.instance_min_kept=0"):
        with pytest.raises(VilError, match="GmmConfig"):
            load_config(LearnConfig, None, [bad])
    assert load_config(LearnConfig, None, ["gmm.instance_trials=3"]).gmm.instance_trials == 3
