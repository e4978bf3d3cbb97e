"""dm_control suite tasks as Gymnasium pixel environments.

dm_control is imported lazily (inside :class:`DMCEnv`), after the GL backend has
been chosen by :func:`dreamsac.envs.gl.ensure_gl`.
"""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np

from .gl import close_at_exit
from .wrappers import rescale_action, unit_action_space

# dm_control.suite.ALL_TASKS (dm_control 1.0.34), kept static so that listing names
# needs neither dm_control nor OpenGL; tests check it against the installed suite.
SUITE_TASKS = {
    "acrobot": ("swingup", "swingup_sparse"),
    "ball_in_cup": ("catch",),
    "cartpole": ("balance", "balance_sparse", "swingup", "swingup_sparse", "two_poles",
                 "three_poles"),
    "cheetah": ("run",),
    "dog": ("stand", "walk", "trot", "run", "fetch"),
    "finger": ("spin", "turn_easy", "turn_hard"),
    "fish": ("upright", "swim"),
    "hopper": ("stand", "hop"),
    "humanoid": ("stand", "walk", "run", "run_pure_state"),
    "humanoid_CMU": ("stand", "walk", "run"),
    "lqr": ("lqr_2_1", "lqr_6_2"),
    "manipulator": ("bring_ball", "bring_peg", "insert_ball", "insert_peg"),
    "pendulum": ("swingup",),
    "point_mass": ("easy", "hard"),
    "quadruped": ("walk", "run", "escape", "fetch"),
    "reacher": ("easy", "hard"),
    "stacker": ("stack_2", "stack_4"),
    "swimmer": ("swimmer6", "swimmer15"),
    "walker": ("stand", "walk", "run"),
}
ALIASES = {"cup_catch": ("ball_in_cup", "catch")}  # DreamerV3's name

CONTROL_STEP_LIMIT = 1000  # episode length in dm_control control steps, as in DreamerV3
DEFAULT_REPEAT = 2


def dmc_tasks() -> dict[str, tuple[str, str]]:
    """Map '<domain>_<task>' (and aliases) to (domain, task)."""
    tasks = {f"{d}_{t}": (d, t) for d, names in SUITE_TASKS.items() for t in names}
    tasks.update(ALIASES)
    return tasks


class DMCEnv(gym.Env):
    """One dm_control task with pixel observations, action repeat and [-1, 1] actions.

    Observations: ``{"image": uint8 (size, size, 3)}``, rendered once per agent step
    from ``camera`` (default 2 for quadruped, else 0). Rewards are summed over the
    repeated control steps. ``terminated`` is True only when dm_control ends the
    episode with discount 0; dm_control's own time limit is disabled and the limit
    is applied by :class:`~dreamsac.envs.wrappers.TimeLimit` (``default_time_limit``
    = ceil(1000 / repeat) agent steps). Info is empty (no ``success`` key for DMC).
    """

    metadata = {"render_modes": ["rgb_array"]}
    render_mode = "rgb_array"

    def __init__(self, domain: str, task: str, seed: int | None = 0, *, size: int = 64,
                 repeat: int = DEFAULT_REPEAT, shadows: bool = True, camera: int | None = None):
        from dm_control import suite

        if repeat < 1:
            raise ValueError(f"repeat must be >= 1, got {repeat}")
        self._env = suite.load(domain, task,
                               task_kwargs={"random": seed, "time_limit": float("inf")})
        self._size, self.repeat = size, repeat
        self._camera = camera if camera is not None else (2 if domain == "quadruped" else 0)
        if not shadows:
            self.physics.model.light_castshadow[:] = 0
        spec = self._env.action_spec()
        self._low = np.broadcast_to(spec.minimum, spec.shape).astype(np.float64)  # (A,)
        self._high = np.broadcast_to(spec.maximum, spec.shape).astype(np.float64)  # (A,)
        self.action_space = unit_action_space(spec.shape[0])
        self.observation_space = gym.spaces.Dict(
            {"image": gym.spaces.Box(0, 255, (size, size, 3), np.uint8)})
        self.default_time_limit = math.ceil(CONTROL_STEP_LIMIT / repeat)
        self._image = None  # (size, size, 3) uint8, last rendered frame
        self._closed = False

    @property
    def physics(self):
        """The dm_control ``Physics`` of the task."""
        return self._env.physics

    def reset(self, *, seed: int | None = None, options=None):
        super().reset(seed=seed)
        if seed is not None:  # same stream as suite.load(task_kwargs={"random": seed})
            self._env.task.random.seed(seed)
        self._env.reset()
        return self._observe(), {}

    def step(self, action):
        action = rescale_action(action, self._low, self._high)  # (A,) float64
        reward = 0.0
        for _ in range(self.repeat):
            timestep = self._env.step(action)
            reward += timestep.reward or 0.0
            if timestep.last():
                break
        terminated = bool(timestep.last() and timestep.discount == 0)
        truncated = bool(timestep.last() and not terminated)
        return self._observe(), reward, terminated, truncated, {}

    def render(self):
        return self._image

    def close(self):
        if not self._closed:
            self._closed = True
            self._env.physics.free()  # frees the GL contexts now, not at interpreter exit

    def _observe(self) -> dict:
        first = self._image is None
        self._image = self.physics.render(self._size, self._size, camera_id=self._camera).copy()
        if first:
            close_at_exit(self)
        return {"image": self._image}
