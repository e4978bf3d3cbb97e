"""Gymnasium-Robotics Fetch tasks as pixel environments with a goal vector.

gymnasium_robotics is imported lazily (inside :class:`FetchEnv`), after the GL
backend has been chosen by :func:`dreamsac.envs.gl.ensure_gl`.
"""

from __future__ import annotations

import contextlib
import io
import math

import gymnasium as gym
import numpy as np

from dreamsac.errors import ConfigError

from .fetch_objects import multi_object_push
from .gl import close_at_exit
from .variants import VariantHost
from .wrappers import rescale_action, unit_action_space

FETCH_TASKS = {"reach": "FetchReach", "push": "FetchPush", "slide": "FetchSlide"}
VERSION = "v4"
DEFAULT_REPEAT = 1


def _register_robotics() -> None:
    # Importing gymnasium_robotics registers its envs and prints a notice about
    # Adroit reward changes to stderr; it does not concern Fetch, so hide it.
    with contextlib.redirect_stderr(io.StringIO()):
        import gymnasium_robotics
    gym.register_envs(gymnasium_robotics)


class FetchEnv(VariantHost, gym.Env):
    """FetchReach/Push/Slide-v4 with observations ``{"image": uint8 (size, size, 3),
    "goal": float32 (3,) = desired_goal}``; no other state is exposed.

    ``reward_type="dense"`` selects the ``Fetch*Dense-v4`` variant. Rewards are
    summed over ``repeat`` simulator steps and the frame is rendered once per agent
    step. Info at every step: ``success`` (float, ``is_success`` after the last
    repeat). Never terminates; ``default_time_limit`` = ceil(50 / repeat). With a ``variant``
    (:mod:`dreamsac.envs.variants`) the reset info holds ``variant``.

    ``n_objects`` > 1 (FetchPush only) adds blocks ``object1``... with free joints, placed on
    the table at every reset apart from block 0 and the gripper; the goal stays on block 0.
    ``set_view(azimuth, elevation)``: azimuth in degrees added to the default camera's 132,
    elevation in degrees above the horizontal (default camera: 14).
    """

    metadata = {"render_modes": ["rgb_array"]}
    render_mode = "rgb_array"

    def __init__(self, task: str, seed: int | None = 0, *, size: int = 64,
                 repeat: int = DEFAULT_REPEAT, shadows: bool = True,
                 reward_type: str = "sparse", n_objects: int = 1, variant=None,
                 split: str = "train"):
        if reward_type not in ("sparse", "dense"):
            raise ConfigError(f"reward_type must be 'sparse' or 'dense', got {reward_type!r}")
        if repeat < 1:
            raise ConfigError(f"repeat must be >= 1, got {repeat}")
        _register_robotics()
        env_id = f"{FETCH_TASKS[task]}{'Dense' if reward_type == 'dense' else ''}-{VERSION}"
        if n_objects != 1 and task != "push":
            raise ConfigError(f"n_objects applies to fetch:push only, got task {task!r}")
        if n_objects == 1:
            self._env = gym.make(env_id, render_mode="rgb_array", width=size, height=size,
                                 disable_env_checker=True).unwrapped  # no TimeLimit: ours is outside
        else:
            self._env = multi_object_push(n_objects, reward_type, size)
        self.n_objects = n_objects
        if not shadows:  # the Fetch scenes already disable shadows, so this changes nothing today
            self._env.model.light_castshadow[:] = 0
        self.repeat = repeat
        self._low = self._env.action_space.low.astype(np.float64)  # (4,)
        self._high = self._env.action_space.high.astype(np.float64)  # (4,)
        self.action_space = unit_action_space(self._low.shape[0])
        self.observation_space = gym.spaces.Dict({
            "image": gym.spaces.Box(0, 255, (size, size, 3), np.uint8),
            "goal": gym.spaces.Box(-np.inf, np.inf, (3,), np.float32),
        })
        self.default_time_limit = math.ceil(gym.spec(env_id).max_episode_steps / repeat)
        self._pending_seed = seed  # used by the first reset() that gets no seed
        self._image = None  # (size, size, 3) uint8, last rendered frame
        self._closed = False
        self._init_variant(variant, split, seed)

    @property
    def mj_model(self):
        """The raw ``mujoco.MjModel`` (what variants change)."""
        return self._env.model

    @property
    def goal_center(self) -> np.ndarray:
        """Centre of FetchReach's goal box: the initial gripper position (3,)."""
        return self._env.initial_gripper_xpos[:3].copy()

    def set_goal(self, goal: np.ndarray) -> None:
        self._env.goal = np.asarray(goal, np.float64).copy()
        self._last_obs = self._env._get_obs()

    def render_from(self, azimuth: float, elevation: float = 15.0) -> np.ndarray:
        """The current state from the camera at (azimuth, elevation) (see set_view); the env's
        own view is restored. (size, size, 3) uint8."""
        cam = self._env.mujoco_renderer._get_viewer("rgb_array").cam
        saved = (cam.azimuth, cam.elevation)
        self.set_view(azimuth, elevation)
        try:
            return np.array(self._env.render(), np.uint8)
        finally:
            cam.azimuth, cam.elevation = saved

    def set_view(self, azimuth: float = 0.0, elevation: float = 15.0) -> None:
        cam = self._env.mujoco_renderer._get_viewer("rgb_array").cam
        defaults = self._env.mujoco_renderer.default_cam_config
        cam.azimuth = defaults["azimuth"] + azimuth
        cam.elevation = -elevation

    def reset(self, *, seed: int | None = None, options=None):
        super().reset(seed=seed)
        if seed is None:
            seed, self._pending_seed = self._pending_seed, None
        values = self._variant_before(seed)
        obs, _ = self._env.reset(seed=seed)
        self._last_obs = obs
        info = self._variant_after(values)  # may move the goal (and update _last_obs)
        return self._observe(self._last_obs), info

    def step(self, action):
        action = rescale_action(action, self._low, self._high)  # (4,) float64
        reward = 0.0
        for _ in range(self.repeat):
            obs, r, terminated, truncated, info = self._env.step(action)
            reward += float(r)
            if terminated or truncated:
                break
        info = {"success": float(info["is_success"])}
        return self._observe(obs), reward, bool(terminated), bool(truncated), info

    def render(self):
        return self._image

    def close(self):
        if not self._closed:
            self._closed = True
            self._env.close()  # frees the renderer's GL context

    def _observe(self, obs: dict) -> dict:
        first = self._image is None
        self._image = np.array(self._env.render(), np.uint8)  # copy: (size, size, 3)
        if first:
            close_at_exit(self)
        return {"image": self._image, "goal": obs["desired_goal"].astype(np.float32)}
