"""Opening recordings: the native Rerun viewer, or the web viewer served on localhost.

Both use the ``rerun`` binary that ships inside the ``rerun-sdk`` wheel (package ``rerun_cli``).
"""

from __future__ import annotations

import importlib.util
import os
import socket
import subprocess
import tempfile
import time
import urllib.parse
import urllib.request
from dataclasses import dataclass
from pathlib import Path
from typing import IO

from vil_app.errors import VilError

RRD_MAGIC = b"RRF2"


def rerun_binary() -> Path:
    """Path of the native ``rerun`` executable bundled with rerun-sdk."""
    spec = importlib.util.find_spec("rerun_cli")
    if spec is None or not spec.submodule_search_locations:
        raise VilError(
            "the rerun viewer is missing: install rerun-sdk (pip install 'rerun-sdk>=0.41,<0.42')"
        )
    exe = Path(next(iter(spec.submodule_search_locations))) / "rerun"
    if not exe.is_file():
        raise VilError(f"the rerun viewer binary {exe} is missing; reinstall rerun-sdk")
    return exe


def check_rrd(path: str | Path) -> Path:
    """The path if it is a readable Rerun recording, else a VilError saying what is wrong."""
    path = Path(path)
    if not path.exists():
        raise VilError(f"recording {path} does not exist; pass the .rrd file a command wrote")
    if not path.is_file():
        raise VilError(f"{path} is not a file; pass an .rrd recording")
    try:
        with path.open("rb") as f:
            head = f.read(4)
    except OSError as e:
        raise VilError(f"cannot read recording {path}: {e}") from e
    if head != RRD_MAGIC:
        raise VilError(
            f"{path} is not a Rerun recording (.rrd): it does not start with the RRD header"
        )
    return path


def port_free(port: int, host: str = "127.0.0.1") -> bool:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        try:
            s.bind((host, port))
        except OSError:
            return False
    return True


def free_port(host: str = "127.0.0.1") -> int:
    """A TCP port that is free right now."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((host, 0))
        return int(s.getsockname()[1])


def web_viewer_url(host: str, web_port: int, grpc_port: int) -> str:
    """URL of the web viewer that loads the recording proxied by the gRPC server."""
    data = urllib.parse.quote(f"rerun+http://{host}:{grpc_port}/proxy", safe="")
    return f"http://{host}:{web_port}/?url={data}"


@dataclass
class WebViewer:
    """A running ``rerun --web-viewer`` process serving one recording."""

    process: subprocess.Popen
    url: str
    log: IO[bytes]

    def stop(self, timeout: float = 10.0) -> None:
        if self.process.poll() is None:
            self.process.terminate()
            try:
                self.process.wait(timeout=timeout)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait()
        self.log.close()


def serve_web(
    path: str | Path,
    host: str = "127.0.0.1",
    web_port: int = 9090,
    grpc_port: int = 9876,
    ready_timeout_s: float = 60.0,
    env: dict[str, str] | None = None,
) -> WebViewer:
    """Start the web viewer for ``path`` on ``host``; returns once its HTTP port answers."""
    path = check_rrd(path)
    for what, port in (("web viewer", web_port), ("gRPC", grpc_port)):
        if not port_free(port, host):
            raise VilError(
                f"{what} port {port} on {host} is in use; pick another with --web-port / --grpc-port"
            )
    cmd = [
        str(rerun_binary()),
        "--web-viewer",
        "--bind",
        host,
        "--web-viewer-port",
        str(web_port),
        "--port",
        str(grpc_port),
        str(path),
    ]
    # A file, not a pipe, for the viewer's log: an unread pipe would block it once full.
    log = tempfile.TemporaryFile()  # noqa: SIM115  (closed by WebViewer.stop)
    proc = subprocess.Popen(
        cmd, env=env, stdin=subprocess.DEVNULL, stdout=log, stderr=subprocess.STDOUT
    )
    viewer = WebViewer(process=proc, url=web_viewer_url(host, web_port, grpc_port), log=log)
    deadline = time.monotonic() + ready_timeout_s
    try:
        _wait_ready(viewer, log, host, web_port, deadline)
    except BaseException:
        viewer.stop()
        raise
    return viewer


def _wait_ready(
    viewer: WebViewer, log: IO[bytes], host: str, web_port: int, deadline: float
) -> None:
    proc = viewer.process
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            log.seek(0)
            err = log.read().decode(errors="replace")
            raise VilError(
                f"the rerun web viewer exited with code {proc.returncode}: {err.strip()[-500:]}"
            )
        try:
            with urllib.request.urlopen(f"http://{host}:{web_port}/", timeout=2) as r:
                if r.status == 200:
                    return
        except OSError:
            time.sleep(0.25)
    raise VilError(f"the rerun web viewer did not answer on http://{host}:{web_port}/ in time")


def has_display() -> bool:
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def open_native(path: str | Path) -> int:
    """Open ``path`` in the native viewer and wait until it is closed; returns its exit code."""
    path = check_rrd(path)
    if not has_display():
        raise VilError(
            "no display found (DISPLAY/WAYLAND_DISPLAY unset); use `vil-app view FILE --web`"
        )
    return subprocess.call([str(rerun_binary()), str(path)])
