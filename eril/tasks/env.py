"""Gymnasium environments of the 12 tasks: one key action per ``step``, work in ``info``.

Registered ids ``eril/<task>-v0``, e.g. ``gymnasium.make("eril/close_jar-v0")``. RLBench's
protocol: an episode ends on success (checked at every control tick, so a motion stops as
soon as the task is solved), on an invalid action, or after 25 key actions.

Whatever a policy proposes ends at most its episode: any failure while executing one key
action (NaN values, an IK target out of reach, a plan that cannot be found, a path that toppra
cannot time, unstable physics, or an unexpected exception from MuJoCo, mink, OMPL or toppra)
ends the episode as an invalid action, with ``"<ExceptionType>: <message>"`` in
``info["invalid_action"]``. Misuse of the environment itself (an action of the wrong shape,
a variation that is not an integer in range, ``step`` after the episode ended) raises
:class:`EnvUsageError` / :class:`ResetNeededError`: that is a bug in the caller, not a bad proposal.

Observation (a dict):
- ``robot_state``: the paper's 21-D s_k (7 joint angles, 7 joint velocities, TCP xyz, TCP quaternion xyzw)
- ``gripper_open``: 1 if the fingers are more than 95 % open
- ``task_state``: the task's low-dimensional object state
- ``<camera>_rgb`` (H, W, 3) uint8 and ``<camera>_depth`` (H, W) float32 [m], for the cameras asked for
- ``point_cloud`` (N, 6) float32: xyz [m] + RGB [0, 1] of RLBench's four cameras, if asked for
"""

from __future__ import annotations

import numbers
from typing import Any

import gymnasium as gym
import numpy as np

from eril.errors import ErilError, failure_reason
from eril.sim.cameras import IMAGE_SIZE, CameraRig
from eril.sim.executor import PandaSim, SimConfig
from eril.sim.key_action import ACTION_DIM, KeyAction
from eril.sim.point_cloud import CLOUD_CAMERAS, fuse_point_cloud
from eril.sim.scene import CAMERA_NAMES, WORKSPACE_MAX, WORKSPACE_MIN
from eril.tasks.registry import TASK_NAMES, make_task

MAX_KEY_ACTIONS = 25  # RLBench / PerAct / RVT-2 evaluation protocol


class EnvUsageError(ErilError, ValueError):
    """The environment was called wrongly: an action of the wrong shape, a bad variation."""


class ResetNeededError(ErilError, gym.error.ResetNeeded):
    """``step`` after the episode ended (or before the first ``reset``): call ``env.reset()``."""


class TaskEnv(gym.Env):
    """One task, key-action level control."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 20}

    def __init__(
        self,
        task: str,
        cameras: tuple[str, ...] = (),
        image_size: int = IMAGE_SIZE,
        point_cloud: int = 0,
        sim_config: SimConfig | None = None,
        max_key_actions: int = MAX_KEY_ACTIONS,
        render_mode: str | None = None,
        render_camera: str = "front",
    ):
        self.task = make_task(task)
        unknown = [c for c in cameras if c not in CAMERA_NAMES]
        if unknown:
            raise ValueError(f"unknown cameras {unknown}; available: {list(CAMERA_NAMES)}")
        self.scene = self.task.build_scene()
        self.sim = PandaSim(self.scene, config=sim_config)
        self.cameras = tuple(cameras)
        self.image_size = image_size
        if isinstance(point_cloud, bool) or not isinstance(point_cloud, int) or point_cloud < 0:
            raise EnvUsageError(f"point_cloud must be a number of points (0: none), got {point_cloud!r}")
        self.point_cloud = point_cloud
        self.max_key_actions = max_key_actions
        self.render_mode = render_mode
        self.render_camera = render_camera
        self._rig: CameraRig | None = None
        self._rng = np.random.default_rng()
        self.variation = 0
        self.k = 0
        self._done = True  # no episode until reset

        self.sim.reset()
        self.task.reset(self.sim, 0, np.random.default_rng(0))
        task_dim = self.task.low_dim_state(self.sim).shape[0]
        spaces: dict[str, gym.Space] = {
            "robot_state": gym.spaces.Box(-np.inf, np.inf, (21,), np.float64),
            "gripper_open": gym.spaces.Box(0.0, 1.0, (1,), np.float64),
            "task_state": gym.spaces.Box(-np.inf, np.inf, (task_dim,), np.float64),
        }
        for cam in self.cameras:
            spaces[f"{cam}_rgb"] = gym.spaces.Box(0, 255, (image_size, image_size, 3), np.uint8)
            spaces[f"{cam}_depth"] = gym.spaces.Box(0.0, np.inf, (image_size, image_size), np.float32)
        if point_cloud:
            spaces["point_cloud"] = gym.spaces.Box(-np.inf, np.inf, (point_cloud, 6), np.float32)
        self.observation_space = gym.spaces.Dict(spaces)
        low = np.concatenate([WORKSPACE_MIN, -np.ones(4), [0.0, 0.0]])
        high = np.concatenate([WORKSPACE_MAX, np.ones(4), [1.0, 1.0]])
        self.action_space = gym.spaces.Box(low, high, (ACTION_DIM,), np.float64)

    # ---------------------------------------------------------------- gym
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        if seed is not None:
            self._rng = np.random.default_rng(seed)
        options = options or {}
        variation = options.get("variation")
        if variation is None:
            variation = int(self._rng.integers(self.task.num_variations))
        self.variation = self._check_variation(variation)
        self.task.reset(self.sim, self.variation, np.random.default_rng(int(self._rng.integers(2**63))))
        self.k = 0
        self._done = False
        info = {"variation": self.variation, "description": self.task.describe(self.variation)}
        return self._observe(), info

    def step(self, action: np.ndarray):
        if self._done:
            raise ResetNeededError(
                f"{self.task.name}: the episode has ended (success, invalid action or {self.max_key_actions} key "
                "actions) or was never started; call env.reset() before env.step()"
            )
        action = self._check_action(action)
        self.k += 1
        info: dict[str, Any] = {"key_action": self.k - 1, "invalid_action": None}
        try:
            key_action = KeyAction.from_array(action)
            result = self.sim.execute(key_action, should_stop=lambda: self.task.success(self.sim))
            info.update(
                work=result.work,
                n_steps=result.n_steps,
                joint_path_length=result.joint_path_length,
                collided=result.collided,
                motion=result.motion,
                clipped=result.clipped,
            )
            success = bool(self.task.check_success(self.sim))
        except MemoryError:
            raise
        except Exception as exc:
            # ErilError covers what eril detects itself (InvalidActionError incl. TimingError,
            # SimulationError). The last-resort catch is deliberate: an exception that a library
            # raises inside one key action (mink, OMPL, toppra, MuJoCo) is a property of that
            # action, and must end its episode, never the evaluation or reproduce run around it.
            info.update(work=0.0, n_steps=0, joint_path_length=0.0, collided=False, motion="invalid")
            info["invalid_action"] = failure_reason(exc, f"{self.task.name}: a key action")
            success = False
        info["success"] = success
        terminated = success or info["invalid_action"] is not None
        truncated = not terminated and self.k >= self.max_key_actions
        self._done = terminated or truncated
        return self._observe(), float(success), terminated, truncated, info

    def _check_action(self, action: Any) -> np.ndarray:
        """The action as a float64 (9,) array, or EnvUsageError: never reshaped or truncated."""
        try:
            array = np.asarray(action, dtype=np.float64)
        except (TypeError, ValueError) as exc:
            raise EnvUsageError(f"the action must be {ACTION_DIM} numbers, got {action!r}") from exc
        if array.shape != (ACTION_DIM,):
            raise EnvUsageError(
                f"the action must have shape ({ACTION_DIM},) [x, y, z, qx, qy, qz, qw, gripper_open, "
                f"ignore_collisions], got shape {array.shape}"
            )
        return array

    def _check_variation(self, variation: Any) -> int:
        n = self.task.num_variations
        if isinstance(variation, bool) or not isinstance(variation, numbers.Integral):
            # 1.5 or "2" would otherwise be truncated or parsed silently into another variation
            raise EnvUsageError(f"{self.task.name}: variation must be an integer 0..{n - 1}, got {variation!r}")
        if not 0 <= int(variation) < n:
            raise EnvUsageError(f"{self.task.name}: variation must be in 0..{n - 1}, got {variation}")
        return int(variation)

    def render(self) -> np.ndarray | None:
        if self.render_mode != "rgb_array":
            return None
        return self._camera_rig().render(self.sim.data, self.render_camera).rgb

    def close(self) -> None:
        if self._rig is not None:
            self._rig.close()
            self._rig = None

    # ------------------------------------------------------------- helpers
    def _camera_rig(self) -> CameraRig:
        if self._rig is None:  # GL context created lazily, in the process that renders
            self._rig = CameraRig(self.sim.model, size=self.image_size)
        return self._rig

    def _observe(self) -> dict[str, np.ndarray]:
        state = self.sim.observe()
        obs = {
            "robot_state": state.to_vector(),
            "gripper_open": np.array([float(state.gripper_open)]),
            "task_state": self.task.low_dim_state(self.sim).astype(np.float64),
        }
        frames = {}
        for cam in dict.fromkeys([*self.cameras, *(CLOUD_CAMERAS if self.point_cloud else ())]):
            frames[cam] = self._camera_rig().render(self.sim.data, cam)
        for cam in self.cameras:
            obs[f"{cam}_rgb"] = frames[cam].rgb
            obs[f"{cam}_depth"] = np.nan_to_num(frames[cam].depth, posinf=0.0).astype(np.float32)
        if self.point_cloud:
            obs["point_cloud"] = fuse_point_cloud([frames[c] for c in CLOUD_CAMERAS], self.point_cloud)
        return obs


def register_envs() -> None:
    """Register ``eril/<task>-v0`` for the 12 tasks (idempotent)."""
    for name in TASK_NAMES:
        env_id = f"eril/{name}-v0"
        if env_id not in gym.registry:
            gym.register(id=env_id, entry_point="eril.tasks.env:TaskEnv", kwargs={"task": name})


register_envs()
