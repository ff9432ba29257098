"""``vil-app bench sim --quick`` runs and reports the numbers it promises."""

from __future__ import annotations

from vil_app.bench import get_suite


def test_bench_sim_quick(tmp_path) -> None:
    res = get_suite("sim").run(out_dir=tmp_path, quick=True, seed=0)
    assert res["trial_wall_s_mean"] > 0 and res["trials_per_s_2_workers"] > 0
    assert res["batch_success_rate"] == 1.0
    assert res["ik_reachability"] > 0.5
    assert res["roundtrip_max_pos_mm"] < 1.0 and res["roundtrip_max_rot_deg"] < 0.5
