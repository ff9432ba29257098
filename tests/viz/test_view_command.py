"""``vil-app view``: clear errors for bad files; ``--web`` serves a recording (real Chromium)."""

from __future__ import annotations

import io
import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import trimesh

from vil_app.errors import VilError
from vil_app.viz.viewer import check_rrd, free_port, port_free, rerun_binary, web_viewer_url

CHROMIUM = Path("/usr/bin/chromium")
CHROMIUM_FLAGS = [
    "--no-sandbox",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--use-gl=angle",
    "--use-angle=swiftshader",
    "--enable-unsafe-swiftshader",
]
MAGENTA = (255, 0, 255)


def _env(tmp_path: Path) -> dict[str, str]:
    return dict(
        os.environ, XDG_CONFIG_HOME=str(tmp_path / "config"), XDG_DATA_HOME=str(tmp_path / "data")
    )


def _cli(*args: str, env: dict[str, str]) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "vil_app.cli", *args],
        capture_output=True,
        check=False,
        text=True,
        env=env,
        timeout=120,
    )


def test_bad_files_give_clear_errors(tmp_path: Path) -> None:
    with pytest.raises(VilError, match="does not exist"):
        check_rrd(tmp_path / "missing.rrd")
    with pytest.raises(VilError, match="not a file"):
        check_rrd(tmp_path)
    junk = tmp_path / "junk.rrd"
    junk.write_text("hello")
    with pytest.raises(VilError, match="not a Rerun recording"):
        check_rrd(junk)
    env = _env(tmp_path)
    for args, msg in (
        ((str(tmp_path / "missing.rrd"), "--web"), "does not exist"),
        ((str(junk), "--web"), "not a Rerun recording"),
    ):
        r = _cli("view", *args, env=env)
        assert r.returncode == 2 and msg in r.stderr, (r.returncode, r.stderr)
    # A valid recording but no display: the native viewer is refused with a pointer to --web.
    good = tmp_path / "good.rrd"
    _write_recording(good)
    no_display = {k: v for k, v in env.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
    r = _cli("view", str(good), env=no_display)
    assert r.returncode == 2 and "--web" in r.stderr, (r.returncode, r.stderr)
    # A port already taken is reported, not left to the viewer to fail on.
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        busy = s.getsockname()[1]
        r = _cli("view", str(good), "--web", "--web-port", str(busy), env=env)
    assert r.returncode == 2 and "in use" in r.stderr, (r.returncode, r.stderr)
    assert rerun_binary().is_file()
    assert web_viewer_url("127.0.0.1", 9090, 9876) == (
        "http://127.0.0.1:9090/?url=rerun%2Bhttp%3A%2F%2F127.0.0.1%3A9876%2Fproxy"
    )


def _write_recording(path: Path) -> None:
    """A recording whose 3D view and rgb image are dominated by one saturated magenta."""
    from vil_app.geometry.se3 import make_T
    from vil_app.rendering.camera import Intrinsics, look_at
    from vil_app.rendering.raycast import Light, SceneObject, render_rgbd
    from vil_app.viz.blueprint import send_blueprint
    from vil_app.viz.core import close_recording, log_mesh, open_recording, set_frame
    from vil_app.viz.rgbd import log_rgbd

    box = trimesh.creation.box((0.4, 0.4, 0.4))
    K = Intrinsics.azure_kinect_nfov_binned()
    T_cam = look_at(np.array([0.0, -0.5, 0.4]), np.zeros(3))
    flat = Light(ambient=1.0, diffuse=0.0, headlight=0.0)
    frame = render_rgbd([SceneObject("box", box, make_T(), color=MAGENTA)], K, T_cam, light=flat)
    rec = open_recording("vil-app-view-test", path)
    send_blueprint(rec, "demo")
    log_mesh(rec, "demo/objects/source", box, color=MAGENTA)
    for i in range(2):
        set_frame(rec, i)
        log_rgbd(rec, "demo/camera", frame, K, T_cam)
    close_recording(rec)


def _magenta_fraction(png: bytes) -> float:
    from PIL import Image

    a = np.asarray(Image.open(io.BytesIO(png)).convert("RGB")).astype(int)
    m = (a[..., 0] > 170) & (a[..., 2] > 170) & (a[..., 1] < 100)
    return float(m.mean())


@pytest.mark.slow
@pytest.mark.browser
def test_web_viewer_renders_recording_in_chromium(tmp_path: Path) -> None:
    if not CHROMIUM.is_file():
        pytest.fail("Debian's chromium is needed for this test: apt-get install -y chromium")
    from playwright.sync_api import sync_playwright

    rrd = tmp_path / "view.rrd"
    _write_recording(rrd)
    web_port, grpc_port = free_port(), free_port()
    while grpc_port == web_port:
        grpc_port = free_port()
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "vil_app.cli",
            "view",
            str(rrd),
            "--web",
            "--web-port",
            str(web_port),
            "--grpc-port",
            str(grpc_port),
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        env=_env(tmp_path),
    )
    try:
        url = None
        deadline = time.monotonic() + 90
        assert proc.stdout is not None
        while url is None and time.monotonic() < deadline:
            line = proc.stdout.readline()
            if not line:
                break
            if line.strip().startswith("http://"):
                url = line.strip()
        assert url == web_viewer_url("127.0.0.1", web_port, grpc_port), url

        from playwright.sync_api import TimeoutError as PlaywrightTimeout

        with sync_playwright() as p:
            browser = p.chromium.launch(
                executable_path=str(CHROMIUM), args=CHROMIUM_FLAGS, headless=True
            )
            try:
                page = browser.new_page(viewport={"width": 1280, "height": 800})
                page.goto(url)
                prev, shot, frac = None, b"", 0.0
                deadline = time.monotonic() + 120
                while time.monotonic() < deadline:
                    time.sleep(2.0)
                    try:  # Chromium 156 holds screenshots while the viewer's wasm starts (~40 s on 2 cores)
                        shot = page.screenshot(timeout=15_000)
                    except PlaywrightTimeout:
                        continue
                    frac = _magenta_fraction(shot)
                    if shot == prev and frac > 0.0:
                        break  # two identical screenshots with content: the viewer has settled
                    prev = shot
                (tmp_path / "viewer.png").write_bytes(shot)
            finally:
                browser.close()
        # The magenta rgb image covers about 1.1 % of the 1280x800 window and the box in the 3D view
        # about 0.9 % (the rest of the box is hidden by the depth points); before loading: 0 %.
        assert frac > 0.015, (
            f"recording not visible in the web viewer (magenta {frac:.3%}); see {tmp_path}/viewer.png"
        )
    finally:
        proc.terminate()
        proc.wait(timeout=30)
    deadline = time.monotonic() + 10
    while not port_free(web_port) and time.monotonic() < deadline:
        time.sleep(0.2)
    assert port_free(web_port), "the rerun web viewer kept running after `vil-app view` was stopped"
