"""Small wrappers and helpers shared by the DMC and Fetch environments."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

from dreamsac.errors import ConfigError


def unit_action_space(dim: int) -> gym.spaces.Box:
    """The agent-facing action space: Box(-1, 1, (dim,), float32)."""
    return gym.spaces.Box(-1.0, 1.0, (dim,), np.float32)


def rescale_action(action, low: np.ndarray, high: np.ndarray) -> np.ndarray:
    """Clip ``action`` (A,) to [-1, 1] and map it linearly onto [low, high] (A,).

    Out-of-range actions are clipped, not rejected. Dimensions whose bounds are
    not finite pass through unchanged (after clipping).
    """
    action = np.clip(np.asarray(action, np.float64).reshape(low.shape), -1.0, 1.0)  # (A,)
    finite = np.isfinite(low) & np.isfinite(high)  # (A,)
    low, span = np.where(finite, low, 0.0), np.where(finite, high - low, 0.0)
    return np.where(finite, low + (action + 1.0) * 0.5 * span, action)


class Wrapper(gym.Wrapper):
    """gym.Wrapper that forwards unknown public attributes (e.g. ``physics``) inward.

    Gymnasium 1.x removed attribute forwarding from wrappers; our two wrappers are
    thin enough that forwarding keeps ``env.physics`` and friends convenient.
    """

    def __getattr__(self, name: str) -> Any:
        if name.startswith("_") or name == "env":
            raise AttributeError(name)
        return getattr(self.env, name)


class TimeLimit(Wrapper):
    """Sets ``truncated=True`` once ``time_limit`` agent steps have run since reset."""

    def __init__(self, env: gym.Env, time_limit: int):
        super().__init__(env)
        if time_limit < 1:
            raise ConfigError(f"time_limit must be >= 1, got {time_limit}")
        self.time_limit = int(time_limit)
        self._steps = 0

    def reset(self, **kwargs):
        self._steps = 0
        return self.env.reset(**kwargs)

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        self._steps += 1
        truncated = bool(truncated or self._steps >= self.time_limit)
        return obs, reward, terminated, truncated, info


class EpisodeStats(Wrapper):
    """Adds ``episode_return`` (float) and ``episode_length`` (int, agent steps) to the
    info of the step that ends an episode (terminated or truncated)."""

    def __init__(self, env: gym.Env):
        super().__init__(env)
        self._return, self._length = 0.0, 0

    def reset(self, **kwargs):
        self._return, self._length = 0.0, 0
        return self.env.reset(**kwargs)

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        self._return += float(reward)
        self._length += 1
        if terminated or truncated:
            info = {**info, "episode_return": self._return, "episode_length": self._length}
        return obs, reward, terminated, truncated, info
