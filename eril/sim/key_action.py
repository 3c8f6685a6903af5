"""The 9-D key action of the paper and of RVT-2: [x, y, z, qx, qy, qz, qw, gripper_open,
ignore_collisions] (position in m, world frame; quaternion xyzw)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from eril.errors import InvalidActionError

ACTION_DIM = 9


@dataclass(frozen=True)
class KeyAction:
    position: np.ndarray  # (3,) target TCP position [m], world frame
    quaternion: np.ndarray  # (4,) target TCP orientation, xyzw, unit norm
    gripper_open: bool
    ignore_collisions: bool

    @staticmethod
    def from_array(action: np.ndarray | list[float]) -> KeyAction:
        """Validate a 9-D action; the quaternion is normalised, the two flags thresholded at 0.5."""
        a = np.asarray(action, dtype=np.float64).reshape(-1)
        if a.shape != (ACTION_DIM,):
            raise InvalidActionError(
                f"a key action has {ACTION_DIM} values [x, y, z, qx, qy, qz, qw, gripper_open, "
                f"ignore_collisions], got {a.shape[0]}"
            )
        if not np.all(np.isfinite(a)):
            bad = [i for i in range(ACTION_DIM) if not np.isfinite(a[i])]
            raise InvalidActionError(f"key action has non-finite values at indices {bad}: {a.tolist()}")
        norm = float(np.linalg.norm(a[3:7]))
        if norm < 1e-6:
            raise InvalidActionError(f"key action quaternion {a[3:7].tolist()} has zero norm; give a rotation")
        return KeyAction(
            position=a[:3].copy(),
            quaternion=a[3:7] / norm,
            gripper_open=bool(a[7] > 0.5),
            ignore_collisions=bool(a[8] > 0.5),
        )

    def to_array(self) -> np.ndarray:
        return np.concatenate(
            [self.position, self.quaternion, [float(self.gripper_open), float(self.ignore_collisions)]]
        )
