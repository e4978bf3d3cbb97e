"""dm_control suite tasks as Gymnasium pixel environments.

dm_control is imported lazily (inside :class:`DMCEnv`), after the GL backend has
been chosen by :func:`dreamsac.envs.gl.ensure_gl`.
"""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np

from dreamsac.errors import ConfigError

from .gl import close_at_exit
from .variants import VariantHost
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


class DMCEnv(VariantHost, gym.Env):
    """One dm_control task with pixel observations, action repeat and [-1, 1] actions.

    Observations: ``{"image": uint8 (size, size, 3)}``, rendered once per agent step
    from ``camera`` (default 2 for quadruped, else 0). Rewards are summed over the
    repeated control steps. ``terminated`` is True only when dm_control ends the
    episode with discount 0; dm_control's own time limit is disabled and the limit
    is applied by :class:`~dreamsac.envs.wrappers.TimeLimit` (``default_time_limit``
    = ceil(1000 / repeat) agent steps). Step info is empty (no ``success`` key for DMC);
    with a ``variant`` (see :mod:`dreamsac.envs.variants`) the reset info holds ``variant``.

    ``set_view(azimuth, elevation)`` switches rendering to a free camera on a sphere around
    the scene: azimuth in degrees from the task's side view (MuJoCo azimuth 90), elevation in
    degrees above the horizontal; it looks at the model's centre (fixed camera 0) or follows
    the root body's centre of mass (tracking camera 0, e.g. Walker), at camera 0's distance.
    """

    metadata = {"render_modes": ["rgb_array"]}
    render_mode = "rgb_array"

    def __init__(self, domain: str, task: str, seed: int | None = 0, *, size: int = 64,
                 repeat: int = DEFAULT_REPEAT, shadows: bool = True, camera: int | None = None,
                 variant=None, split: str = "train"):
        from dm_control import suite

        if repeat < 1:
            raise ConfigError(f"repeat must be >= 1, got {repeat}")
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
        self.domain = domain
        self._view = None        # (azimuth, elevation) of the free camera, or None: camera id
        self._free_camera = None
        self._init_variant(variant, split, seed)

    @property
    def physics(self):
        """The dm_control ``Physics`` of the task."""
        return self._env.physics

    @property
    def mj_model(self):
        """The raw ``mujoco.MjModel`` (what variants change)."""
        return self._env.physics.model.ptr

    def set_view(self, azimuth: float = 0.0, elevation: float = 15.0) -> None:
        self._view = (float(azimuth), float(elevation))

    def render_from(self, azimuth: float, elevation: float = 15.0) -> np.ndarray:
        """The current state seen from the free camera at (azimuth, elevation); the env's own
        view is unchanged. (size, size, 3) uint8."""
        view, self._view = self._view, (float(azimuth), float(elevation))
        try:
            return self._render_free().copy()
        finally:
            self._view = view

    def set_goal(self, xy: np.ndarray) -> None:
        """Reacher: move the target to (x, y) in the arena plane."""
        self.physics.named.model.geom_pos["target", "x"] = xy[0]
        self.physics.named.model.geom_pos["target", "y"] = xy[1]
        self.physics.forward()

    def reset(self, *, seed: int | None = None, options=None):
        super().reset(seed=seed)
        if seed is not None:  # same stream as suite.load(task_kwargs={"random": seed})
            self._env.task.random.seed(seed)
        values = self._variant_before(seed)
        self._env.reset()
        info = self._variant_after(values)
        return self._observe(), info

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
        if self._view is None:
            self._image = self.physics.render(self._size, self._size, camera_id=self._camera).copy()
        else:
            self._image = self._render_free().copy()
        if first:
            close_at_exit(self)
        return {"image": self._image}

    def _render_free(self) -> np.ndarray:
        from dm_control.mujoco import MovableCamera

        physics = self.physics
        if self._free_camera is None:
            self._free_camera = MovableCamera(physics, self._size, self._size)
        model, data = physics.model, physics.data
        cam = 0 if model.ncam else None
        tracking = cam is not None and model.cam_mode[cam] in (1, 2)
        if tracking:  # follow the root body, at camera 0's offset distance
            lookat = data.subtree_com[1].copy()
            distance = float(np.linalg.norm(model.cam_pos[cam]))
        else:
            lookat = model.stat.center.copy()
            distance = (float(np.linalg.norm(data.cam_xpos[cam] - lookat)) if cam is not None
                        else 1.5 * float(model.stat.extent))
        azimuth, elevation = self._view
        self._free_camera.set_pose(lookat, distance, 90.0 + azimuth, -elevation)
        return self._free_camera.render()
