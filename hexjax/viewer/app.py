"""The viewer's server and the robot drawn in it: what replay and live mode share.

``start_server`` opens a viser server on 127.0.0.1 unless told otherwise: the viewer has no
authentication, and in live mode whoever reaches the port drives the robot, so a wider bind is
only made on request and with a warning. ``RobotScene`` draws one robot (and its scene) from the
conversions of ``hexjax.viewer.convert`` and poses it from body transforms; the ghost overlay is
a second ``RobotScene`` with a lower opacity.

Nothing here reads files: replay reads MCAP episodes through ``hexjax.data`` (JSON and images,
never pickles) and live mode loads checkpoints through ``hexjax.wbc.checkpoint`` (orbax arrays and
a JSON sidecar), so opening a file never runs code from it.
"""

from __future__ import annotations

import ipaddress
import socket
import threading
import warnings
from collections.abc import Callable, Sequence

import mujoco
import numpy as np
import viser
from jaxtyping import Float

from hexjax.errors import ConfigError
from hexjax.viewer import convert

DEFAULT_HOST = "127.0.0.1"
DEFAULT_PORT = 8080


class ExposedViewerWarning(UserWarning):
    """The viewer was bound to an address other machines can reach."""


def is_loopback(host: str) -> bool:
    """True when ``host`` only accepts connections from this machine."""
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def free_port(host: str = DEFAULT_HOST) -> int:
    """A TCP port nobody listens on right now (for tests and ``--port 0``)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind((host, 0))
        return int(sock.getsockname()[1])


def start_server(host: str = DEFAULT_HOST, port: int = DEFAULT_PORT) -> viser.ViserServer:
    """A viser server on ``host:port`` (port 0: a free one), z up, default lights."""
    if not 0 <= port < 65536:
        raise ConfigError(f"port must be in 0..65535, got {port}")
    if not is_loopback(host):
        warnings.warn(
            f"the viewer binds {host}: anyone who can reach {host}:{port} sees the robot and, in "
            "live mode, drives it (there is no authentication); keep the default 127.0.0.1 and "
            "use an SSH tunnel (ssh -L 8080:127.0.0.1:8080 ...) unless you mean it",
            ExposedViewerWarning,
            stacklevel=2,
        )
    if port == 0:
        port = free_port(host if is_loopback(host) else "0.0.0.0")
    server = viser.ViserServer(host=host, port=port, verbose=False)
    server.scene.set_up_direction("+z")
    return server


def run_panel(
    make_panel: Callable[[viser.ViserServer], object],
    describe: str,
    host: str,
    port: int,
    stop: threading.Event | None,
) -> None:
    """Start a server, build the panel on it (``make_panel(server)``, an object with
    ``run(stop)``), print where to open it (``describe`` names the mode) and block until ``stop``
    is set or Ctrl-C; the server stops either way."""
    server = start_server(host, port)
    stop = stop or threading.Event()
    try:
        panel = make_panel(server)
        print(f"hexjax viewer ({describe}): http://{host}:{server.get_port()}")
        panel.run(stop)
    except KeyboardInterrupt:
        pass
    finally:
        server.stop()


def look_at(server: viser.ViserServer, target: Sequence[float], distance: float = 3.0) -> None:
    """Point every new client's camera at ``target`` from the front-left, slightly above."""
    target = np.asarray(target, float)
    offset = distance * np.array([0.55, -0.75, 0.35])
    server.initial_camera.position = tuple(target + offset)
    server.initial_camera.look_at = tuple(target)
    server.initial_camera.up = (0.0, 0.0, 1.0)


class RobotScene:
    """One robot and its scene in a viser scene: body frames holding their geoms' meshes.

    ``set_pose`` moves the bodies (``nbody`` transforms per frame); ``opacity`` below 1 draws a
    translucent copy, which is how the UPP's predicted future (the ghost) is shown. With
    ``robot_only`` the world body's geoms (floor, tables) are left out, so a ghost never draws a
    second floor.
    """

    def __init__(
        self,
        server: viser.ViserServer,
        model: mujoco.MjModel,
        root: str = "/robot",
        opacity: float = 1.0,
        robot_only: bool = False,
        tint: tuple[int, int, int] | None = None,
        groups: tuple[int, ...] | None = None,
    ):
        if not 0.0 < opacity <= 1.0:
            raise ConfigError(f"opacity must be in (0, 1], got {opacity}")
        self.server, self.model, self.root = server, model, root.rstrip("/")
        names = convert.body_names(model)
        self.frames = [
            server.scene.add_frame(f"{self.root}/{names[b]}", show_axes=False)
            for b in range(model.nbody)
        ]
        self.meshes = []
        for visual in convert.model_visuals(model, groups):
            if robot_only and visual.body == 0:
                continue
            # Planes have one side; a floor seen from below (or a ghost) should not vanish.
            is_plane = model.geom_type[visual.geom] == mujoco.mjtGeom.mjGEOM_PLANE
            self.meshes.append(
                server.scene.add_mesh_simple(
                    f"{self.root}/{names[visual.body]}/geom_{visual.geom}",
                    visual.vertices,
                    visual.faces,
                    color=tint or visual.rgb_uint8,
                    opacity=None if opacity >= 1.0 else opacity * float(visual.rgba[3]),
                    side="double" if is_plane else "front",
                    flat_shading=not is_plane and len(visual.faces) < 64,
                    cast_shadow=opacity >= 1.0,
                    receive_shadow=opacity >= 1.0,
                    position=visual.pos,
                    wxyz=visual.wxyz,
                )
            )

    def set_pose(
        self, body_pos: Float[np.ndarray, "nbody 3"], body_wxyz: Float[np.ndarray, "nbody 4"]
    ) -> None:
        """Move every body to its world pose (rows of ``xpos``/``xquat``)."""
        if body_pos.shape != (self.model.nbody, 3) or body_wxyz.shape != (self.model.nbody, 4):
            raise ConfigError(
                f"body poses need shapes ({self.model.nbody}, 3) and ({self.model.nbody}, 4), got "
                f"{body_pos.shape} and {body_wxyz.shape}"
            )
        with self.server.atomic():
            for frame, pos, wxyz in zip(self.frames, body_pos, body_wxyz, strict=True):
                frame.position = pos
                frame.wxyz = wxyz

    def set_qpos(self, qpos: Float[np.ndarray, " nq"]) -> None:
        """Pose the robot from generalised positions (forward kinematics in C MuJoCo)."""
        pos, wxyz = convert.body_poses(self.model, qpos)
        self.set_pose(pos[0], wxyz[0])

    @property
    def visible(self) -> bool:
        return bool(self.frames[0].visible)

    @visible.setter
    def visible(self, value: bool) -> None:
        for frame in self.frames:
            frame.visible = value
