"""``vil-app bench render --quick`` runs and reports every case."""

from __future__ import annotations

import json
from pathlib import Path

from vil_app.bench import get_suite, write_results


def test_bench_render_quick(tmp_path: Path) -> None:
    suite = get_suite("render")
    res = suite.run(out_dir=tmp_path, quick=True, seed=0)
    cases = {(c["resolution"], c["noise"], c["shadows"]) for c in res["cases"]}
    assert cases == {
        ("640x576", False, False),
        ("640x576", True, False),
        ("320x288", False, False),
        ("320x288", True, False),
        ("640x576", True, True),
    }
    for c in res["cases"]:
        assert c["frames"] == 3 and 0 < c["min_ms"] <= c["median_ms"] <= c["max_ms"]
    assert 3000 <= res["hand_triangles"] <= 8000
    assert res["median_ms_640x576"] == max(
        c["median_ms"] for c in res["cases"] if c["resolution"] == "640x576" and not c["shadows"]
    )
    path = write_results(tmp_path, suite.name, res)
    assert json.loads(path.read_text())["suite"] == "render"
