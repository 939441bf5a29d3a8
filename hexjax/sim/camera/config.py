"""Camera configuration and name resolution, checked once on the host before any tracing."""

from __future__ import annotations

import dataclasses
import math

import mujoco

from hexjax.errors import ConfigError, UnknownNameError


@dataclasses.dataclass(frozen=True)
class CameraConfig:
    """How a head camera renders. Every field is static: changing one retraces the renderer.

    The defaults aim at policy inputs (96 x 96, as small VLA image encoders take), not at looks.
    """

    width: int = 96
    height: int = 96
    # Vertical field of view in degrees; None takes the MJCF camera's ``fovy`` (MuJoCo default 45).
    fovy: float | None = None
    # Clip range in metres. ``far`` is also the depth written where a ray hits nothing.
    near: float = 0.01
    far: float = 10.0
    # Direction the light travels, in the world frame: mostly down and a little forward (+x, the
    # way robots face), so surfaces facing the camera are lit and a box shows three shades.
    light_dir: tuple[float, float, float] = (0.4, 0.25, -1.0)
    # Fraction of the colour a surface keeps with no direct light; the rest scales with cos(angle).
    ambient: float = 0.35
    background: tuple[float, float, float] = (0.55, 0.70, 0.85)
    # MJCF geom groups to render; MuJoCo's viewer shows 0, 1, 2 by default, and robot models
    # (Menagerie, Unitree) put visual geoms in 2 and collision duplicates in 3.
    geom_groups: tuple[int, ...] = (0, 1, 2)
    # Skip the geoms of the body that carries the camera (the head seen from inside). Where a
    # robot's camera hangs on its torso body (the converted Unitree models), the torso goes too.
    exclude_camera_body: bool = True
    # Checker squares on planes, in metres, so that ego-motion shows on a plain floor; 0 disables.
    checker_size: float = 0.5
    # How much darker the dark squares are (0: no pattern, 1: black).
    checker_contrast: float = 0.25
    # Cast a second ray per pixel toward the light; doubles the cost.
    shadows: bool = False
    # Fraction of the direct light a shadow removes.
    shadow_strength: float = 0.6

    def __post_init__(self):
        if self.width < 1 or self.height < 1:
            size = f"{self.width}x{self.height}"
            raise ConfigError(f"camera width and height must be >= 1, got {size}")
        if self.fovy is not None and not 0.0 < self.fovy < 180.0:
            raise ConfigError(f"camera fovy must be in (0, 180) degrees, got {self.fovy}")
        if not 0.0 <= self.near < self.far:
            raise ConfigError(f"camera needs 0 <= near < far, got near={self.near} far={self.far}")
        if len(self.light_dir) != 3 or math.hypot(*self.light_dir) == 0.0:
            raise ConfigError(f"camera light_dir must be a non-zero 3-vector, got {self.light_dir}")
        if len(self.background) != 3:
            raise ConfigError(f"camera background must be an RGB triple, got {self.background}")
        for name in ("ambient", "checker_contrast", "shadow_strength"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ConfigError(f"camera {name} must be in [0, 1], got {getattr(self, name)}")
        if self.checker_size < 0.0:
            raise ConfigError(f"camera checker_size must be >= 0 (0: off), got {self.checker_size}")
        bad = [g for g in self.geom_groups if not 0 <= g < mujoco.mjNGROUP]
        if bad or not self.geom_groups:
            raise ConfigError(
                f"camera geom_groups must be a non-empty subset of 0..{mujoco.mjNGROUP - 1}, "
                f"got {self.geom_groups}"
            )


def camera_names(model: mujoco.MjModel) -> list[str]:
    """Names of the model's cameras, in id order (unnamed cameras appear as '')."""
    return [model.camera(i).name for i in range(model.ncam)]


def camera_id(model: mujoco.MjModel, name: str) -> int:
    """Id of camera ``name`` in a compiled model; the renderer takes ids, configs hold names."""
    cam = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, name)
    if cam < 0:
        valid = [n for n in camera_names(model) if n] or ["(this model has no named camera)"]
        raise UnknownNameError("camera", name, valid)
    return cam
