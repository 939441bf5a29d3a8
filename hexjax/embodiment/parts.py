"""The canonical body-part slots of the humanoid-aligned state (HEX, Sec. 3.3).

Every embodiment's proprioception is read into the same nine slots. A slot an embodiment does not
have is *absent*: it is flagged in a presence mask (never silently zero-filled), and the policy
puts its learned missing-part token there.

Shape legend used across hexjax:
    B  batch            P  canonical parts (9)      D  padded per-part feature width
    T  time (chunk)     E  embodiments              H  forecast horizon
"""

from __future__ import annotations

from typing import Final

CANONICAL_PARTS: Final[tuple[str, ...]] = (
    "left_arm",
    "right_arm",
    "left_hand",
    "right_hand",
    "left_leg",
    "right_leg",
    "head",
    "waist",
    "others",  # IMU (projected gravity, angular velocity), base motion and tactile signals
)
NUM_PARTS: Final[int] = len(CANONICAL_PARTS)
PART_INDEX: Final[dict[str, int]] = {name: i for i, name in enumerate(CANONICAL_PARTS)}

# Joint-carrying parts; `others` holds sensor signals only and takes no joint actions.
JOINT_PARTS: Final[tuple[str, ...]] = CANONICAL_PARTS[:-1]

# Padded per-part widths shared by every embodiment, so that a batch mixing embodiments is one
# array. A 7-joint arm needs 14 state values (position + velocity); `others` needs
# 3 (gravity) + 3 (gyro) + 3 (base velocity) + tactile. Embodiments that exceed these are refused
# at load time with an error naming the constant.
MAX_PART_STATE_DIM: Final[int] = 32
MAX_PART_ACTION_DIM: Final[int] = 16
