"""`rlc view --web`: the printed address opens the served viewer on the recording (not Rerun's welcome page)."""

from __future__ import annotations

import socket
import subprocess
import time
import urllib.request
from pathlib import Path

import pytest
from typer.testing import CliRunner

from rlc_cli.cli import app
from rlc_cli.sinks.rrd import rerun_binary, web_viewer_url


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def recording(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("view") / "run"
    r = CliRunner().invoke(app, ["run", "runner.steps=3", "logging.print_summary=false", f"hydra.run.dir={d}",
                                 f"runner.cache_dir={d.parent / 'cache'}"])
    assert r.exit_code == 0, r.output
    assert (d / "recording.rrd").stat().st_size > 0
    return d


def test_url_names_the_viewer_proxy_and_the_renderer():
    url = web_viewer_url(9090, 9876, "webgl")
    assert url == "http://127.0.0.1:9090/?url=rerun%2Bhttp%3A%2F%2F127.0.0.1%3A9876%2Fproxy&renderer=webgl"
    assert "renderer" not in web_viewer_url(9090, 9876, "webgpu")


def test_bad_renderer_is_a_named_error(recording):
    r = CliRunner().invoke(app, ["view", str(recording), "--web", "--renderer", "opengl"])
    assert r.exit_code == 2 and "--renderer" in r.output


@pytest.fixture
def served(recording):
    exe = rerun_binary()
    if exe is None:
        pytest.skip("the rerun binary (rerun-sdk) is not installed")
    port, grpc = _free_port(), _free_port()
    p = subprocess.Popen([exe, "--web-viewer", "--bind", "127.0.0.1", "--web-viewer-port", str(port), "--port",
                          str(grpc), str(recording / "recording.rrd")], stdout=subprocess.DEVNULL,
                         stderr=subprocess.DEVNULL)
    try:
        url = web_viewer_url(port, grpc, "webgl")
        for _ in range(100):
            try:
                with socket.create_connection(("127.0.0.1", grpc), timeout=0.2), \
                        urllib.request.urlopen(url, timeout=2) as resp:
                    if resp.status == 200:
                        break
            except OSError:
                time.sleep(0.1)
        yield url, grpc
    finally:
        p.terminate()
        p.wait(timeout=10)


def test_served_viewer_answers_at_the_printed_address(served):
    url, grpc = served
    with urllib.request.urlopen(url, timeout=5) as resp:
        html = resp.read().decode()
    assert resp.status == 200 and "Rerun" in html and "re_viewer" in html
    with socket.create_connection(("127.0.0.1", grpc), timeout=2):
        pass  # the recording's gRPC proxy the address names is listening


def test_browser_leaves_the_welcome_page(served, tmp_path):
    """Headless Chromium with software WebGL: load the address, wait for the data, screenshot, and check the viewer
    shows the recording's entities rather than its welcome page. Skipped where no browser can run (this project's
    CI image has no Chromium: `pip install playwright && playwright install chromium` enables it)."""
    sync_api = pytest.importorskip("playwright.sync_api", reason="playwright is not installed")
    url, _ = served
    with sync_api.sync_playwright() as pw:
        try:
            browser = pw.chromium.launch(args=["--use-gl=swiftshader", "--enable-unsafe-swiftshader"])
        except Exception as e:  # noqa: BLE001 - no browser binary downloaded
            pytest.skip(f"no Chromium to launch: {str(e).splitlines()[0]}")
        page = browser.new_page(viewport={"width": 1600, "height": 1000})
        page.goto(url)
        page.wait_for_timeout(15000)
        shot = tmp_path / "viewer.png"
        page.screenshot(path=str(shot))
        text = page.evaluate("document.body.innerText")
        browser.close()
    assert shot.stat().st_size > 10_000
    assert "Welcome to Rerun" not in text
