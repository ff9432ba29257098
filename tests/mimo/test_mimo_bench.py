"""``vil-app bench mimo --quick`` runs end to end on the shipped weights and reports every metric."""

from __future__ import annotations

from pathlib import Path

import pytest


@pytest.mark.slow
def test_bench_mimo_quick(tmp_path: Path) -> None:
    from vil_app.bench import get_suite

    res = get_suite("mimo").run(out_dir=tmp_path, quick=True, seed=0)
    mug = res["per_category"]["mug"]
    assert "mimo4" in mug
    for d in mug.values():
        for k in ("iou_test", "iou_ood", "chamfer_mm_test", "corr_mm", "transfer_success", "transfer_s",
                  "equivariance_rel", "occupancy_qps"):
            assert k in d, k
        assert 0.0 <= d["iou_test"] <= 1.0
        assert d["equivariance_rel"] < 1e-4
    assert (tmp_path / "mimo.md").read_text().count("| mug |") == len(mug)
