"""Overlays drawn over the robot, each fed from plain arrays so any producer can drive it.

* ``TargetMarkers``: commanded targets (hand positions, a base goal) as small spheres.
* ``GhostRobot``: the UPP's predicted future state as a translucent robot (a second
  ``RobotScene`` posed from a predicted canonical part state).
* ``HandTrajectories``: the hand paths of the current action chunk as polylines.
* ``RoutingHeatmap``: MoE routing, expert per body part over time, as an image in the panel.

The array-to-picture steps (``polyline_segments``, ``routing_image``) are pure functions so they
are tested without a browser; the classes only hand their results to viser.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import viser
from jaxtyping import Float, UInt8

from hexjax.embodiment.parts import CANONICAL_PARTS
from hexjax.embodiment.robot import Embodiment
from hexjax.errors import ConfigError
from hexjax.viewer import app, convert

# Colour-blind-safe categorical palette (Okabe-Ito), one colour per expert, cycled past eight.
EXPERT_PALETTE: UInt8[np.ndarray, "8 3"] = np.array(
    [
        [0, 114, 178],
        [230, 159, 0],
        [0, 158, 115],
        [204, 121, 167],
        [86, 180, 233],
        [213, 94, 0],
        [240, 228, 66],
        [0, 0, 0],
    ],
    np.uint8,
)
HAND_COLOURS = ((230, 80, 60), (60, 120, 230))  # left, right


def polyline_segments(points: Float[np.ndarray, "T 3"]) -> Float[np.ndarray, "S 2 3"]:
    """Consecutive point pairs of a path, the (segments, 2, 3) layout viser's lines take."""
    points = np.asarray(points, np.float32)
    if points.ndim != 2 or points.shape[-1] != 3:
        raise ConfigError(f"a path needs shape (T, 3), got {points.shape}")
    return np.stack([points[:-1], points[1:]], axis=1)


def routing_image(
    weights: Float[np.ndarray, "T P E"], cell: tuple[int, int] = (12, 4)
) -> UInt8[np.ndarray, "H W 3"]:
    """A heatmap of MoE routing: row per body part, column per time step, colour per expert.

    A cell takes the colour of the part's top expert, blended towards white as the gate gets
    less certain (top weight 1 -> full colour, uniform over E experts -> white), so both *which*
    expert and *how sure* read off one picture. ``cell`` is (height, width) in pixels.
    """
    weights = np.asarray(weights, np.float32)
    if weights.ndim != 3 or weights.shape[-1] < 1:
        raise ConfigError(f"routing weights need shape (T, P, E), got {weights.shape}")
    n_experts = weights.shape[-1]
    top = weights.argmax(-1)  # (T, P)
    share = weights.max(-1) / np.maximum(weights.sum(-1), 1e-9)  # (T, P) in [1/E, 1]
    floor = 1.0 / n_experts
    certainty = np.clip((share - floor) / max(1.0 - floor, 1e-9), 0.0, 1.0)  # (T, P)
    colour = EXPERT_PALETTE[top % len(EXPERT_PALETTE)].astype(np.float32)  # (T, P, 3)
    blended = 255.0 - certainty[..., None] * (255.0 - colour)
    cells = np.round(blended).astype(np.uint8).transpose(1, 0, 2)  # (P, T, 3)
    return np.repeat(np.repeat(cells, cell[0], axis=0), cell[1], axis=1)


class TargetMarkers:
    """Named target points (e.g. ``left_hand``) drawn as spheres; ``set`` moves or hides them."""

    def __init__(self, server: viser.ViserServer, names: Sequence[str], root: str = "/targets"):
        self.handles = {
            name: server.scene.add_icosphere(
                f"{root}/{name}",
                radius=0.035,
                color=HAND_COLOURS[i % 2],
                opacity=0.8,
                cast_shadow=False,
                visible=False,
            )
            for i, name in enumerate(names)
        }

    def set(self, name: str, position: Float[np.ndarray, " 3"] | None) -> None:
        if name not in self.handles:
            raise ConfigError(f"unknown target {name!r}; targets are {sorted(self.handles)}")
        handle = self.handles[name]
        handle.visible = position is not None
        if position is not None:
            handle.position = np.asarray(position, np.float32)


def robot_bodies(emb: Embodiment) -> list[int]:
    """The bodies of the robot's own kinematic tree (``convert.robot_tree``).

    A task scene adds props, tables and people as further trees; the ghost leaves those out, so
    only the robot is drawn twice.
    """
    return [int(b) for b in np.flatnonzero(convert.robot_tree(emb.mj_model))]


class GhostRobot:
    """The UPP's predicted future state drawn as a translucent copy of the robot (its own tree
    only: a task scene's props are not duplicated)."""

    def __init__(self, server: viser.ViserServer, emb: Embodiment, opacity: float = 0.3):
        self.emb = emb
        self.scene = app.RobotScene(
            server,
            emb.mj_model,
            root="/ghost",
            opacity=opacity,
            robot_only=True,
            tint=(90, 200, 255),
        )
        names = convert.body_names(emb.mj_model)
        keep = {f"/ghost/{names[b]}/" for b in robot_bodies(emb)}
        robot = []
        for mesh in self.scene.meshes:  # names are /ghost/<body>/geom_<id>
            if mesh.name[: mesh.name.rindex("/") + 1] in keep:
                robot.append(mesh)
            else:
                mesh.remove()
        self.scene.meshes = robot
        self.scene.visible = False

    def show_state(
        self,
        part_state: Float[np.ndarray, "P Ds"] | None,
        base_qpos: Float[np.ndarray, " nq"] | None = None,
    ) -> None:
        """Pose the ghost from a (predicted) canonical part state at ``base_qpos``'s base; None
        hides it. The UPP predicts joints, not the floating base, so the ghost stands where the
        robot stands now (pass the current qpos)."""
        if part_state is None:
            self.scene.visible = False
            return
        self.scene.set_qpos(convert.state_qpos(self.emb, part_state, base_qpos))
        self.scene.visible = True


class HandTrajectories:
    """Hand paths of an action chunk: one polyline per hand, replaced on each ``set``."""

    def __init__(self, server: viser.ViserServer, root: str = "/chunk"):
        self.server, self.root = server, root
        self.handles: list = []

    def set(self, paths: Float[np.ndarray, "K T 3"] | None) -> None:
        """Draw ``K`` paths (left hand, right hand, ...) of ``T`` points each; None clears."""
        for handle in self.handles:
            handle.remove()
        self.handles = []
        if paths is None:
            return
        for k, path in enumerate(np.asarray(paths, np.float32)):
            segments = polyline_segments(path)
            if not len(segments):
                continue
            self.handles.append(
                self.server.scene.add_line_segments(
                    f"{self.root}/path_{k}",
                    segments,
                    colors=HAND_COLOURS[k % 2],
                    thickness=4.0,
                    thickness_units="screen",
                )
            )


class RoutingHeatmap:
    """A panel image of MoE routing over time (``routing_image``), with its legend."""

    def __init__(self, server: viser.ViserServer, parts: Sequence[str] = CANONICAL_PARTS):
        self.parts = tuple(parts)
        with server.gui.add_folder("MoE routing", expand_by_default=False):
            self.image = server.gui.add_image(np.full((8, 8, 3), 255, np.uint8))
            self.legend = server.gui.add_markdown("_no routing data yet_")

    def set(self, weights: Float[np.ndarray, "T P E"]) -> None:
        weights = np.asarray(weights)
        if weights.ndim != 3 or weights.shape[1] != len(self.parts):
            raise ConfigError(
                f"routing weights need shape (T, {len(self.parts)}, E) (one row per part of "
                f"{self.parts}), got {weights.shape}"
            )
        self.image.image = routing_image(weights)
        rows = ", ".join(self.parts)
        self.legend.content = (
            f"rows top to bottom: {rows}; time runs left to right; colour = top expert "
            f"(0 blue, 1 orange, 2 green, 3 pink, ...), paler = less certain gate"
        )
