"""Replay mode: an MCAP episode (or a folder of them) played back on its robot.

Episodes store the canonical part state, not MuJoCo's ``qpos``. ``episode_qpos`` rebuilds the
generalised positions the viewer needs:

* joint angles come from the part state through the embodiment's layout (the state's position
  entries *are* qpos entries, ``PartLayout.state_index`` says which);
* a wheeled robot's planar base (x, y, yaw) is integrated from the base velocity the state
  carries in ``others`` (heading-frame vx, vy and yaw rate, at the episode's fps);
* a legged robot's floating base is not in the state. An episode that carries raw per-step
  ``qpos`` (an optional field the data layer may add) is replayed from it exactly; otherwise the
  base stays at the stand pose and the panel says so.

A task episode's raw ``qpos`` is its whole scene's (the robot's, then the props' free joints and
the mannequins'), as ``python -m hexjax.make_data`` and ``eval_vla --save-episodes`` record it:
``episode_model`` rebuilds that scene from the task registry (task, robot and the ``variant`` in
the episode's meta), so the props move with the robot.

Then ``convert.body_poses`` runs forward kinematics once for the whole episode, and playing is
just sending body transforms.
"""

from __future__ import annotations

import os
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import mujoco
import numpy as np
import viser
from jaxtyping import Float

from hexjax import data as hdata
from hexjax import embodiment as hemb
from hexjax.embodiment import state as part_state
from hexjax.embodiment.parts import PART_INDEX
from hexjax.errors import DataError
from hexjax.viewer import app, convert

SPEEDS = ("0.25x", "0.5x", "1x", "2x", "4x")


def episode_files(path: str | os.PathLike) -> list[Path]:
    """The episodes at ``path``: one ``.mcap`` file, or every ``.mcap`` in a folder (sorted)."""
    path = Path(path)
    if path.is_dir():
        files = sorted(p for p in path.glob("*.mcap") if not p.name.startswith("."))
        if not files:
            raise DataError(f"{path} holds no .mcap episodes; record some or pass a file")
        return files
    if not path.is_file():
        raise DataError(f"{path} does not exist; pass an .mcap episode or a folder of them")
    if path.suffix != ".mcap":
        raise DataError(f"{path} is not an .mcap episode; the viewer opens MCAP episodes only")
    return [path]


def episode_model(emb: hemb.Embodiment, episode: hdata.Episode) -> tuple[str, mujoco.MjModel]:
    """The model an episode recorded on ``emb`` is drawn on, and a name for it: the scene of its
    task when its raw ``qpos`` is that scene's (module doc), else the robot's own model."""
    raw = getattr(episode, "qpos", None)
    if raw is None or raw.shape[1] == emb.mj_model.nq:
        return emb.name, emb.mj_model
    from hexjax.sim.tasks import registry

    task, variant = episode.task, str(episode.meta.get("variant", "default"))
    known = (
        task in registry.names()
        and registry.supports(task, emb.name)
        and variant in registry.variants(task)
    )
    if known:
        model = registry.make(task, emb.name, variant).scene.embodiment.mj_model
        if model.nq == raw.shape[1]:
            return f"{task}/{variant} on {emb.name}", model
        other = f"the {variant!r} scene of {task} has {model.nq}"
    else:
        other = f"{task!r} (variant {variant!r}) is no task of this hexjax for {emb.name}"
    raise DataError(
        f"the episode's qpos has {raw.shape[1]} entries per step, but {emb.name} has "
        f"{emb.mj_model.nq} and {other}; it was recorded by another version of hexjax or of its "
        "scene: re-record it with this one"
    )


def episode_qpos(
    emb: hemb.Embodiment, episode: hdata.Episode, model: mujoco.MjModel | None = None
) -> Float[np.ndarray, "T nq"]:
    """Generalised positions of every step of an episode recorded on ``emb`` (module doc), for
    ``model`` (``episode_model``'s; the robot's own when None)."""
    if episode.embodiment != emb.name:
        raise DataError(
            f"the episode was recorded on {episode.embodiment!r}, not {emb.name!r}; "
            f"replay it on embodiment.load({episode.embodiment!r})"
        )
    nq = (emb.mj_model if model is None else model).nq
    raw = getattr(episode, "qpos", None)
    if raw is not None:
        raw = np.asarray(raw, np.float64)
        if raw.shape != (len(episode), nq):
            raise DataError(
                f"episode qpos has shape {raw.shape}, expected ({len(episode)}, {nq}); replay it "
                "with episode_model's model (its task's scene), or re-record it"
            )
        return raw
    lay = part_state.layout(emb)
    if not np.array_equal(episode.state_mask[0], lay.state_index >= 0):
        raise DataError(
            f"the episode's state mask does not match {emb.name}'s part layout; it was recorded "
            "with another version of the robot: re-record it"
        )
    qpos = convert.state_qpos(emb, episode.state)  # (T, nq), base at the stand pose
    if lay.base_qpos.size:
        qpos[:, lay.base_qpos] = _integrate_planar_base(
            emb, episode.state[:, PART_INDEX["others"]], 1.0 / episode.fps
        )
    return qpos


def _integrate_planar_base(
    emb: hemb.Embodiment, others: Float[np.ndarray, "T D"], dt: float
) -> Float[np.ndarray, "T 3"]:
    """(x, y, yaw) of a wheeled base from its heading-frame velocity (``others`` entries 6-8)."""
    start = emb.default_qpos[part_state.layout(emb).base_qpos]
    vel = others[:, 6:9].astype(np.float64)  # (T, 3): vx, vy in the heading frame, yaw rate
    yaw = start[2] + dt * np.concatenate([[0.0], np.cumsum(vel[:-1, 2])])
    c, s = np.cos(yaw), np.sin(yaw)
    world = np.stack([c * vel[:, 0] - s * vel[:, 1], s * vel[:, 0] + c * vel[:, 1]], -1)
    xy = start[:2] + dt * np.concatenate([[[0.0, 0.0]], np.cumsum(world[:-1], axis=0)])
    return np.concatenate([xy, yaw[:, None]], axis=-1)


@dataclass(frozen=True, eq=False)
class LoadedEpisode:
    """An episode with what playing it needs: body poses per step and whether the base is real."""

    path: Path
    episode: hdata.Episode
    body_pos: Float[np.ndarray, "T nbody 3"]
    body_wxyz: Float[np.ndarray, "T nbody 4"]
    base_recorded: bool
    model_name: str  # what it is drawn on (``episode_model``)
    model: mujoco.MjModel

    @classmethod
    def load(cls, path: Path, emb: hemb.Embodiment) -> LoadedEpisode:
        episode = hdata.read_episode(path)
        name, model = episode_model(emb, episode)
        qpos = episode_qpos(emb, episode, model)
        pos, wxyz = convert.body_poses(model, qpos)
        recorded = getattr(episode, "qpos", None) is not None or not emb.floating_base
        return cls(path, episode, pos, wxyz, recorded, name, model)

    def caption(self, t: int) -> str:
        ep = self.episode
        lines = [
            f"**{ep.instruction or '(no instruction)'}**",
            f"task `{ep.task}` on `{ep.embodiment}`, step {t + 1}/{len(ep)} "
            f"({t / ep.fps:.2f} s of {len(ep) / ep.fps:.2f} s)",
            f"stage **{int(ep.stage[t])}**, success **{'yes' if ep.success[t] else 'no'}**",
        ]
        if not self.base_recorded:
            lines.append("_base pose not recorded: the robot is shown on its stand base_")
        return "\n\n".join(lines)


class ReplayPanel:
    """Timeline, play/pause, speed and step controls, camera image and labels for episodes."""

    def __init__(self, server: viser.ViserServer, files: list[Path]):
        self.server, self.files = server, files
        self._lock = threading.RLock()  # GUI callbacks run synchronously on assignment
        self.playing = False
        self.robot: app.RobotScene | None = None
        self.robot_name = ""
        self.current: LoadedEpisode | None = None
        gui = server.gui
        with gui.add_folder("Episode"):
            self.file = gui.add_dropdown(
                "file", [p.name for p in files], initial_value=files[0].name
            )
            self.caption = gui.add_markdown("")
            self.image = gui.add_image(np.zeros((8, 8, 3), np.uint8), label="head camera")
        with gui.add_folder("Playback"):
            self.timeline = gui.add_slider("step", 0, 1, 1, 0)
            self.buttons = gui.add_button_group("control", ["<", "play", ">"])
            self.speed = gui.add_dropdown("speed", SPEEDS, initial_value="1x")
        self.file.on_update(lambda _: self.open(self.files[self._file_index()]))
        self.timeline.on_update(lambda _: self.show(int(self.timeline.value)))
        self.buttons.on_click(lambda event: self._on_button(event.target.value))
        self.open(files[0])

    def _file_index(self) -> int:
        return [p.name for p in self.files].index(self.file.value)

    def open(self, path: Path) -> None:
        """Load an episode and what it is drawn on (rebuilt when that changes), show step 0."""
        info = hdata.read_episode_info(path)
        emb = hemb.load(info.embodiment)
        loaded = LoadedEpisode.load(path, emb)
        with self._lock:
            self.playing = False
            if self.robot is None or self.robot_name != loaded.model_name:
                if self.robot is not None:
                    self.server.scene.remove_by_name(self.robot.root)
                self.robot = app.RobotScene(self.server, loaded.model)
                self.robot_name = loaded.model_name
                app.look_at(self.server, loaded.body_pos[0, 1], distance=3.0)
            self.current = loaded
            self.timeline.max = max(len(loaded.episode) - 1, 1)
            self.timeline.value = 0
        self.show(0)

    def show(self, t: int) -> None:
        with self._lock:
            loaded = self.current
            if loaded is None or self.robot is None:
                return
            t = int(np.clip(t, 0, len(loaded.episode) - 1))
            self.robot.set_pose(loaded.body_pos[t], loaded.body_wxyz[t])
            self.caption.content = loaded.caption(t)
            self.image.image = loaded.episode.image[t]

    def _on_button(self, which: str) -> None:
        if which == "play":
            self.playing = not self.playing
        else:
            self.playing = False
            self.step(-1 if which == "<" else 1)

    def step(self, delta: int) -> None:
        """Move the timeline by ``delta`` steps (wrapping at the end while playing)."""
        if self.current is None:
            return
        n = len(self.current.episode)
        t = int(self.timeline.value) + delta
        self.timeline.value = t % n if self.playing else int(np.clip(t, 0, n - 1))

    def run(self, stop: threading.Event) -> None:
        """Advance the timeline at the episode's fps times the chosen speed until ``stop``."""
        while not stop.is_set():
            fps = self.current.episode.fps if self.current is not None else 30.0
            speed = float(self.speed.value.rstrip("x"))
            if self.playing:
                self.step(1)
            time.sleep(1.0 / (fps * speed))


def serve(
    path: str | os.PathLike,
    host: str = app.DEFAULT_HOST,
    port: int = app.DEFAULT_PORT,
    stop: threading.Event | None = None,
) -> None:
    """Open the replay viewer on ``path`` and block until ``stop`` is set (or Ctrl-C)."""
    files = episode_files(path)
    describe = f"replay, {len(files)} episode(s)"
    app.run_panel(lambda server: ReplayPanel(server, files), describe, host, port, stop)
