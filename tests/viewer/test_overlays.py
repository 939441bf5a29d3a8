"""Overlays from synthetic arrays: routing heatmap colours, path segments, ghost and targets."""

from __future__ import annotations

import numpy as np
import pytest

from hexjax.embodiment.parts import NUM_PARTS
from hexjax.errors import ConfigError
from hexjax.viewer import app, convert, overlays


def test_routing_image_colours_by_top_expert_and_certainty():
    steps, experts = 3, 4
    weights = np.full((steps, NUM_PARTS, experts), 1.0 / experts)  # uniform: unsure -> white
    weights[0, 0] = [0, 0, 1, 0]  # part 0 at t=0: certainly expert 2
    weights[2, 5] = [0.0, 0.7, 0.3, 0.0]  # part 5 at t=2: expert 1, not certain
    image = overlays.routing_image(weights, cell=(2, 3))
    assert image.shape == (NUM_PARTS * 2, steps * 3, 3) and image.dtype == np.uint8
    np.testing.assert_array_equal(image[0, 0], overlays.EXPERT_PALETTE[2])
    np.testing.assert_array_equal(image[1, 2], overlays.EXPERT_PALETTE[2])  # whole cell
    np.testing.assert_array_equal(image[0, 3], [255, 255, 255])  # uniform gate
    # top share 0.7 over 4 experts -> certainty (0.7 - 0.25) / 0.75 = 0.6 of the way to colour
    expected = np.round(255 - 0.6 * (255 - overlays.EXPERT_PALETTE[1].astype(float)))
    np.testing.assert_array_equal(image[10, 6], expected)
    with pytest.raises(ConfigError, match=r"\(T, P, E\)"):
        overlays.routing_image(np.zeros((3, 4)))


def test_polyline_segments_pair_consecutive_points():
    points = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0]], float)
    segments = overlays.polyline_segments(points)
    np.testing.assert_array_equal(segments, [[[0, 0, 0], [1, 0, 0]], [[1, 0, 0], [1, 1, 0]]])
    assert overlays.polyline_segments(points[:1]).shape == (0, 2, 3)


def test_overlays_drive_the_scene(compact, episode_from_qpos, waving_qpos):
    server = app.start_server(port=0)
    try:
        future = episode_from_qpos(compact, waving_qpos(compact, 3)).state[-1]  # (P, Ds)
        ghost = overlays.GhostRobot(server, compact)
        assert not ghost.scene.visible
        base = compact.default_qpos.copy()
        base[:2] = [0.5, -0.25]
        ghost.show_state(future, base_qpos=base)
        assert ghost.scene.visible
        expected, _ = convert.body_poses(
            compact.mj_model, convert.state_qpos(compact, future, base)
        )
        for b in (1, 5, 12):
            np.testing.assert_allclose(ghost.scene.frames[b].position, expected[0, b], atol=1e-6)
        assert all(m.name.startswith("/ghost/") for m in ghost.scene.meshes)
        assert not any("floor" in m.name for m in ghost.scene.meshes)  # robot only

        paths = overlays.HandTrajectories(server)
        paths.set(np.zeros((2, 5, 3)))
        assert len(paths.handles) == 2
        paths.set(None)
        assert paths.handles == []

        targets = overlays.TargetMarkers(server, ["left_hand"])
        targets.set("left_hand", np.array([0.1, 0.2, 0.3]))
        assert targets.handles["left_hand"].visible
        with pytest.raises(ConfigError, match="unknown target"):
            targets.set("tail", None)

        heat = overlays.RoutingHeatmap(server)
        heat.set(np.random.default_rng(0).random((6, NUM_PARTS, 4)))
        assert heat.image.image.shape[0] == NUM_PARTS * 12
        with pytest.raises(ConfigError, match="one row per part"):
            heat.set(np.zeros((6, 3, 4)))
    finally:
        server.stop()
