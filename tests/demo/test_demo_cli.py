"""`vil-app synth-demo` and `vil-app demo check` end to end (subprocess, tiny demo)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]


def run_cli(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "vil_app.cli", *args], capture_output=True, text=True, timeout=300,
                          env={**os.environ, "COLUMNS": "200"}, check=False)


def test_synth_demo_then_check(tmp_path: Path) -> None:
    out = tmp_path / "d"
    r = run_cli("synth-demo", "--task", "pour_bottle", "--out", str(out), "--seed", "4", "--resolution", "160x144",
                "--speed", "3", "--no-rrd")
    assert r.returncode == 0, r.stderr
    assert (out / "task.yaml").is_file() and not (out / "synth_demo.rrd").exists()
    assert "generated_by: vil-app synth-demo --task pour_bottle" in (out / "task.yaml").read_text()
    r = run_cli("demo", "check", str(out))
    assert r.returncode == 0, r.stdout + r.stderr
    assert "pour_bottle" in r.stdout and "160x144" in r.stdout and "15 fps" in r.stdout
    (out / "camera.yaml").unlink()
    r = run_cli("demo", "check", str(out))
    assert r.returncode == 1 and "camera.yaml: missing" in r.stdout


def test_synth_demo_bad_task_is_a_clear_error(tmp_path: Path) -> None:
    r = run_cli("synth-demo", "--task", "juggle", "--out", str(tmp_path / "x"))
    assert r.returncode == 2 and "unknown synthetic demo task 'juggle'" in r.stderr and "Traceback" not in r.stderr
    assert not (tmp_path / "x").exists()


@pytest.mark.parametrize("task", ["place_mug", "pour_mug", "place_bottle", "pour_bottle"])
def test_bundled_demos_pass_check(task: str) -> None:
    d = REPO / "demos" / task
    r = run_cli("demo", "check", str(d))
    assert r.returncode == 0, r.stdout
    size = sum(p.stat().st_size for p in d.rglob("*") if p.is_file())
    assert size < 8 * 1024 * 1024
    assert not list(d.rglob("*.rrd"))
