import json
from pathlib import Path

import pytest

from vil_app.errors import VilError
from vil_app.pipeline.stages import Stage, StageRecord, fingerprint, run_stage


def _stage(calls: list[int], value: int, fail: bool = False) -> Stage[dict]:
    def compute() -> dict:
        calls.append(value)
        if fail:
            raise VilError("no grasp survived")
        return {"v": value}

    return Stage(
        "s",
        compute,
        lambda r, d: (d / "r.json").write_text(json.dumps(r)),
        lambda d: json.loads((d / "r.json").read_text()),
        lambda r: {"v": r["v"]},
    )


def test_cache_reload_and_force(tmp_path: Path) -> None:
    calls: list[int] = []
    recs: list[StageRecord] = []
    assert run_stage(_stage(calls, 1), tmp_path, "k1", False, recs) == {"v": 1}
    assert run_stage(_stage(calls, 2), tmp_path, "k1", False, recs) == {"v": 1}  # cached
    assert calls == [1]
    assert [r.cached for r in recs] == [False, True]
    assert run_stage(_stage(calls, 3), tmp_path, "k2", False, recs) == {"v": 3}  # inputs changed
    assert run_stage(_stage(calls, 4), tmp_path, "k2", True, recs) == {"v": 4}  # forced
    assert calls == [1, 3, 4]


def test_failure_keeps_previous_cache_and_names_stage(tmp_path: Path) -> None:
    calls: list[int] = []
    run_stage(_stage(calls, 1), tmp_path, "k1", False, [])
    with pytest.raises(VilError, match=r"\[s\] no grasp survived"):
        run_stage(_stage(calls, 2, fail=True), tmp_path, "k2", False, [])
    assert json.loads((tmp_path / "s" / "r.json").read_text()) == {"v": 1}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["s"]


def test_fingerprint_tracks_file_content(tmp_path: Path) -> None:
    f = tmp_path / "a.txt"
    f.write_text("1")
    a = fingerprint(f, {"x": 1})
    assert a == fingerprint(f, {"x": 1})
    f.write_text("2")
    assert a != fingerprint(f, {"x": 1})
    assert fingerprint(tmp_path) != fingerprint(tmp_path / "missing")
