import subprocess
import sys

from vil_app import __version__


def run_cli(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "vil_app.cli", *args], capture_output=True, text=True, timeout=120
    )


def test_version() -> None:
    r = run_cli("--version")
    assert r.returncode == 0
    assert r.stdout.strip() == f"vil-app {__version__}"


def test_help_lists_commands() -> None:
    r = run_cli("--help")
    assert r.returncode == 0
    assert "bench" in r.stdout


def test_unknown_bench_is_a_clear_error() -> None:
    r = run_cli("bench", "no-such-suite")
    assert r.returncode == 2
    assert "unknown benchmark 'no-such-suite'" in r.stderr
    assert "Traceback" not in r.stderr
