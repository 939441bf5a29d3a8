"""The viewer in a real browser: headless Chromium (WebGL via SwiftShader) loads the replay page
from a local server and the screenshot must show the robot's colours, not a blank canvas."""

from __future__ import annotations

import shutil
import subprocess

import numpy as np
import pytest
from PIL import Image

from hexjax import data as hdata
from hexjax.viewer import app, replay

WINDOW = (1000, 700)


def _chromium() -> str | None:
    return shutil.which("chromium") or shutil.which("chromium-browser")


def screenshot(url: str, out, window=WINDOW, budget_ms: int = 8000) -> Image.Image:
    """Load ``url`` in headless Chromium with software WebGL and save a screenshot to ``out``."""
    cmd = [
        _chromium(),
        "--headless",
        "--no-sandbox",
        "--disable-gpu",
        "--use-gl=swiftshader",
        "--enable-unsafe-swiftshader",
        f"--window-size={window[0]},{window[1]}",
        f"--virtual-time-budget={budget_ms}",
        f"--screenshot={out}",
        url,
    ]
    subprocess.run(cmd, check=True, capture_output=True, timeout=75)
    return Image.open(out).convert("RGB")


@pytest.fixture
def replay_server(tmp_path, compact, episode_from_qpos, waving_qpos):
    """A replay viewer of a compact-robot episode on a free 127.0.0.1 port, stopped afterwards."""
    path = hdata.write_episode(
        tmp_path / "ep.mcap", episode_from_qpos(compact, waving_qpos(compact, 3))
    )
    server = app.start_server(port=0)
    panel = replay.ReplayPanel(server, [path])
    app.look_at(server, (0.0, 0.0, 0.7), distance=2.5)
    yield f"http://127.0.0.1:{server.get_port()}/", panel
    server.stop()


@pytest.mark.skipif(
    _chromium() is None, reason="needs Debian's chromium: apt-get install -y chromium"
)
def test_robot_is_drawn_in_headless_chromium(replay_server, tmp_path):
    url, _ = replay_server
    # A loaded machine can end Chromium's virtual-time budget before the scene has arrived over
    # the websocket, or stall Chromium itself (it once hung past 90 s while the rest of the
    # suite filled both cores): up to three loads, each with a longer budget, until the legs are
    # drawn.
    blue_legs = None
    for attempt in range(3):
        try:
            shot = screenshot(url, tmp_path / f"shot{attempt}.png", budget_ms=8000 * (attempt + 1))
        except subprocess.TimeoutExpired:
            continue
        image = np.asarray(shot).astype(int)
        assert image.shape == (WINDOW[1], WINDOW[0], 3)
        # The 3D view left of the GUI panel, clear of the toast (top left) and axes (bottom left).
        view = image[160:620, 200:620]
        r, g, b = view[..., 0], view[..., 1], view[..., 2]
        blue_legs = (b - r > 60) & (b > 120)  # compact's legs, rgba (0.2, 0.45, 0.8)
        orange_arms = (r - b > 60) & (g > 80) & (r > 150)  # compact's arms
        if blue_legs.sum() > 300:
            break
    assert blue_legs is not None, "headless Chromium hung on every one of three loads"
    assert blue_legs.sum() > 300, "the robot's legs are not in the screenshot"
    assert orange_arms.sum() > 100, "the robot's arms are not in the screenshot"
    assert view.std() > 10, "the canvas is uniform"
