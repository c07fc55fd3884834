"""`rlc view --web`: the printed address opens the served viewer on the recording (not Rerun's welcome page)."""

from __future__ import annotations

import contextlib
import os
import socket
import subprocess
import time
import urllib.request
from pathlib import Path

import pytest
from typer.testing import CliRunner

from rlc_cli.cli import app
from rlc_cli.sinks.rrd import rerun_binary, web_viewer_url


# Debian's chromium (apt-get install chromium; .ci/run installs it), driven by Playwright without a browser download
CHROMIUM = os.environ.get("RLC_CHROMIUM", "/usr/bin/chromium")
# no background connections: this project's machines have a closed network, and refused connections slow the start
QUIET = ["--no-first-run", "--disable-background-networking", "--disable-component-update", "--disable-sync"]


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


@contextlib.contextmanager
def _viewer(rrd: Path | None):
    """The rerun web viewer serving `rrd` (None: no recording, its welcome page) on free ports, answering at the
    address `rlc view --web` prints; (url, grpc port)."""
    exe = rerun_binary()
    if exe is None:
        pytest.skip("the rerun binary (rerun-sdk) is not installed")
    port, grpc = _free_port(), _free_port()
    p = subprocess.Popen([exe, "--web-viewer", "--bind", "127.0.0.1", "--web-viewer-port", str(port), "--port",
                          str(grpc), *([str(rrd)] if rrd is not None else [])], stdout=subprocess.DEVNULL,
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


@pytest.fixture
def served(recording):
    with _viewer(recording / "recording.rrd") as served:
        yield served


def test_served_viewer_answers_at_the_printed_address(served):
    url, grpc = served
    with urllib.request.urlopen(url, timeout=5) as resp:
        html = resp.read().decode()
    assert resp.status == 200 and "Rerun" in html and "re_viewer" in html
    with socket.create_connection(("127.0.0.1", grpc), timeout=2):
        pass  # the recording's gRPC proxy the address names is listening


def _colours(png: bytes) -> dict:
    """Pixel counts of the recording's own colours in a screenshot: the plan and the next step's tube box in the 3D
    view (orange, [255, 127, 14]), the state and input traces of the time-series views (blue, [31, 119, 180]) and
    red (the limit lines, the rotor arrows; the constraint bounds open hidden since issue 30)."""
    import io

    import numpy as np
    from PIL import Image
    a = np.asarray(Image.open(io.BytesIO(png)).convert("RGB")).astype(int)[40:]  # not the top bar (its
    # orange "Software rasterizer" note is on every page)
    orange = (np.abs(a[..., 0] - 255) < 40) & (np.abs(a[..., 1] - 127) < 40) & (a[..., 2] < 80)
    red = (a[..., 0] > 200) & (a[..., 1] < 80) & (a[..., 2] < 80)
    blue = (np.abs(a[..., 0] - 31) < 30) & (np.abs(a[..., 1] - 119) < 30) & (np.abs(a[..., 2] - 180) < 30)
    return {"orange": int(orange.sum()), "red": int(red.sum()), "blue": int(blue.sum())}


def _shows_the_recording(c: dict) -> bool:
    """The recording's pixels are on screen (measured on the 3-step altitude run: about 1175 orange and 570 blue
    with the data; the welcome page 0 of either, 130-180 orange in an SDK version that drew notice icons)."""
    return c["orange"] > 600 and c["blue"] > 200


def _browser(pw):
    """Debian's Chromium through Playwright (no download), software WebGL; a skip where none can start, a failure
    where RLC_REQUIRE_BROWSER=1 (.ci/run installs the browser and sets it, so CI never skips this silently)."""
    try:
        return pw.chromium.launch(executable_path=CHROMIUM if Path(CHROMIUM).is_file() else None,
                                  args=["--use-gl=swiftshader", "--enable-unsafe-swiftshader", *QUIET])
    except Exception as e:  # noqa: BLE001 - no browser binary
        if os.environ.get("RLC_REQUIRE_BROWSER") == "1":
            raise
        pytest.skip(f"no Chromium to launch: {str(e).splitlines()[0]}")


def _shots_until(page, enough, timeout_s: float) -> dict:
    """Screenshots of the page until `enough(colours)` or the deadline (software rendering: a screenshot takes
    seconds); the last colours."""
    deadline = time.monotonic() + timeout_s
    while True:
        c = _colours(page.screenshot(timeout=90_000))  # software rendering under load: a slow screenshot
        if enough(c) or time.monotonic() > deadline:
            return c
        page.wait_for_timeout(1000)


def test_browser_shows_the_recording(served, tmp_path):
    """Headless Chromium with software WebGL: the printed address loads the viewer on the recording, and the
    recording's own pixels appear (the orange plan and tube box in the 3D view, the blue traces in the state plots:
    `_shows_the_recording`),
    within 120 s (measured here: about 30 s under load). The page's DOM text is empty (egui draws on a canvas), so
    the check is on the pixels. The screenshot is kept in the test's folder."""
    sync_api = pytest.importorskip("playwright.sync_api", reason="playwright is not installed")
    url, _ = served
    with sync_api.sync_playwright() as pw:
        browser = _browser(pw)
        page = browser.new_page(viewport={"width": 1600, "height": 1000})
        page.goto(url)
        seen = _shots_until(page, _shows_the_recording, 120)
        page.screenshot(path=str(tmp_path / "viewer.png"), timeout=90_000)
        browser.close()
    assert _shows_the_recording(seen), seen


def test_browser_without_a_recording_shows_none_of_its_pixels(tmp_path):
    """The control for the check above: the same viewer served with no recording (its welcome page) does not pass
    `_shows_the_recording`, so that check can fail."""
    sync_api = pytest.importorskip("playwright.sync_api", reason="playwright is not installed")
    with _viewer(None) as (url, _), sync_api.sync_playwright() as pw:
        browser = _browser(pw)
        page = browser.new_page(viewport={"width": 1600, "height": 1000})
        page.goto(url)
        page.wait_for_timeout(5000)  # the welcome page is drawn within seconds; one screenshot of it
        seen = _shots_until(page, lambda c: False, 0)
        page.screenshot(path=str(tmp_path / "welcome.png"), timeout=90_000)
        browser.close()
    assert not _shows_the_recording(seen), seen
