"""The three built-in humanoids: MuJoCo models written with `mujoco.MjSpec` from primitives.

They need no meshes and no downloads, so they are the offline default robots. They differ the way
HEX's training embodiments differ (legged vs wheeled, with or without hands, head, waist DoFs,
tactile), so a model trained across them has to use the canonical-part representation.

=========  =====================  ====================================================
robot      size                   actuated joints (canonical part: count)
=========  =====================  ====================================================
compact    1.32 m, 34 kg          legs 6+6, waist 3, arms 7+7, hands 2+2, head 2 = 35
           (Unitree G1 sized)     tactile: 2 finger-pad touch sensors per hand
tall       1.79 m, 49 kg          legs 5+5, waist 1 (`torso_joint`), arms 4+4 = 19
           (Unitree H1 sized)     no hands, fixed head (camera only), no tactile
wheeled    1.49 m, 78 kg          base 3 (`base_x`, `base_y`, `base_yaw`: velocity servos,
           (AgiBot-G1-like)       |v| <= 1 m/s, |w| <= 1.5 rad/s), waist 2 (lift 0-0.35 m,
                                  pitch), arms 7+7, hands 2+2, head 2 = 25
=========  =====================  ====================================================

Facts shared by all three:

* Joint names, axes, ranges, torque limits, armature and link masses of the legged robots follow
  the public Unitree G1 / H1 descriptions (joint names end in `_joint`, as Unitree's do). Zero pose:
  legs straight, arms hanging with the forearms pointing forward (elbow 0 is a right angle).
  Sign conventions: +x forward, +y left, +z up; pitch joints turn about +y (hip/knee/ankle/
  elbow flexion has the Unitree signs: knee flexion > 0, forward arm raise < 0), left roll/yaw
  ranges are mirrored on the right. Gripper fingers close with positive angles; head pitch > 0
  looks down.
* PD gains are position-servo gains (kp, kv). The leg gains are higher than those usually used to
  train G1/H1 policies (ankle 40 N m/rad there) because the `stand` keyframe must hold *passively*:
  the combined ankle stiffness must exceed m g h_com (about 225 N m/rad for `compact`, 440 for
  `tall`), and knee/hip stiffness must keep the gravity sag from carrying the centre of mass off
  the feet. Ankles: compact 300, tall 500 N m/rad.
* Physics: 500 Hz (`timestep` 0.002 s), control at 50 Hz (`CTRL_DT` 0.02 s, 10 physics steps),
  implicitfast integrator, pyramidal friction cone, Newton solver with 5 iterations and 8 line
  search iterations, Euler damping disabled; suited to MJX.
* Contacts: every geom has contype = conaffinity = 0. Legged robots collide only through explicit
  `<pair>`s between four sole spheres per foot (`<side>_foot_<i>`) and the `floor` plane. The
  wheeled robot's planar base joints carry its weight, so its wheels need no floor contact (and
  wheel slip would fight the velocity servos); its only pair, chassis bottom (`base_bottom`, 4 cm
  up) vs floor, never becomes active and exists because MJX 3.17 cannot build touch sensors for a
  model without any contact candidate. Tasks that manipulate objects add
  their own pairs (e.g. with the finger geoms `<side>_hand_thumb` / `<side>_hand_index`); until
  then the touch sensors read zero.
* Mass lives in the visual geoms (group 2), inertia is derived from their shapes; collision geoms
  are group 3, sites group 4. Every geom has an rgba, one colour per body region.

The contract each robot module satisfies (the embodiment registry relies on exactly this):

* `DESCRIPTION: str` one line; `CTRL_DT: float = 0.02`.
* `build_spec() -> mujoco.MjSpec`: the whole scene (floor geom `floor` with a material, a light,
  the robot, MJX options above, timestep 0.002) with a keyframe `stand`: feet on the floor (sole
  within 1 mm of z = 0, base height computed, not tuned), knees slightly bent, arms relaxed, and
  `ctrl` = the standing targets (0 for velocity servos). Each call builds a fresh spec.
* Legged robots: a freejoint `floating_base` on the root body `pelvis`.
* One actuator per actuated joint, named as the joint: a position servo with kp and kv,
  ctrlrange = joint range, forcerange = torque limit (ctrl/force limited); the wheeled base has
  velocity servos instead.
* Sites: `left_hand`, `right_hand` (grasp point), `torso`, `imu` (pelvis of legged robots, torso
  of the wheeled one), `head_camera` (head, looking forward, same pose as the camera) and, for
  legged robots, `left_foot` / `right_foot` at the sole centre; the wheeled robot adds `base` (base
  centre on the floor). A camera `head_camera` (fovy 80) looks along the head's +x.
* Sensors: `imu_gyro` (gyro), `imu_quat` (framequat), `imu_acc` (accelerometer) on `imu`; touch
  sensors `left_hand_touch_<i>` / `right_hand_touch_<i>` (0 thumb, 1 index) on finger pads.
* `PARTS: dict[str, tuple[str, ...]]`: canonical joint part -> ordered joint names (absent parts
  omitted); `BASE_JOINTS: tuple[str, ...]` the base joints that go to the `others` slot (empty for
  legged robots); `SITES: dict[str, str]` role -> site name; `TACTILE: tuple[str, ...]` touch
  sensor names. Modules hold names only; ids and sizes come from the compiled model.

`BUILTINS` maps each robot name to its module, imported on first access (nothing happens at
import time of this package).
"""

from __future__ import annotations

import importlib
from types import ModuleType
from typing import Final

NAMES: Final[tuple[str, ...]] = ("compact", "tall", "wheeled")


def __getattr__(name: str) -> dict[str, ModuleType]:
    if name == "BUILTINS":
        return {robot: importlib.import_module(f"{__name__}.{robot}") for robot in NAMES}
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = ["BUILTINS", "NAMES"]
