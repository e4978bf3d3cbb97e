"""The one policy loop: environments, a policy, and the replay steps and episodes they make.

Like DreamerV3's `embodied.Driver` (danijar/dreamerv3), one `Driver.step` serves every caller:
training (`train.Trainer.run`, step by step over N envs), its greedy evaluation
(`Trainer.evaluate`), `dreamsac evaluate`'s episodes (`evaluation.evaluate.collect`) and
`dreamsac collect` (`offline.collect`), the last three episode by episode (`Driver.episode`).

Environments are gymnasium vector envs with NEXT_STEP autoreset (the contract in
`dreamsac.envs.vector`); `single(env)` presents one env as a batch of one. A policy is any
callable `obs -> actions` with obs the batched observations (N, ...) plus `is_first` (N,)
and actions float32 (N, A) in [-1, 1]: `AgentPolicy` (an agent's actor and its recurrent
state) or `uniform(rng, shape)`.

`is_first` in the policy's obs marks the envs whose latest observation is an episode's first
(the reset observation), exactly the replay steps with `is_first`: the policy restarts its state
there from the initial state and no previous action, as the world model does in training
(DreamerV3 does the same). The action taken on an episode's last observation is ignored by the
env (the autoreset step comes next). Setting the flag one step early, on the observation that
ends an episode, would filter the first latent of every later training episode from the previous
episode's last frame and a discarded action.
"""

from __future__ import annotations

from typing import Callable, Iterator

import gymnasium as gym
import numpy as np
from gymnasium.vector import AutoresetMode, SyncVectorEnv

Policy = Callable[[dict], np.ndarray]
Emitted = tuple[int, dict, "dict | None"]  # (env index, replay step, finished episode's stats or None)


class StepStream:
    """Turns a vector env's batched steps into per-environment replay steps (DreamerV3 layout:
    image, <vector keys>, action a_{t-1}, reward r_t, is_first, is_terminal, is_last).

    With NEXT_STEP autoreset, the step after an episode's last one returns the reset
    observation of that env: it becomes an `is_first` step with zero action and reward.
    `info_keys` are copied from the env's info into its steps where present (e.g. the
    probes' `energy` and `state`). An episode's stats: `return` (the float64 sum of the env's
    rewards), `length` (agent steps), and `success` (Fetch: its last step's).
    """

    def __init__(self, num_envs: int, action_dim: int, info_keys: tuple[str, ...] = ()):
        self.n, self.a, self.info_keys = num_envs, action_dim, info_keys
        self.last = np.ones(num_envs, bool)   # the next observation of each env starts an episode
        self.first = np.ones(num_envs, bool)  # the latest observation of each env starts an episode
        self.returns = np.zeros(num_envs)
        self.lengths = np.zeros(num_envs, int)

    def emit(self, obs: dict, action: np.ndarray | None, reward, terminated, truncated, info) -> Iterator[Emitted]:
        for i in range(self.n):
            first = bool(self.last[i])
            step = {k: np.asarray(v[i]) for k, v in obs.items()}
            step["action"] = np.zeros(self.a, np.float32) if first or action is None else action[i].astype(np.float32)
            step["reward"] = np.float32(0.0 if first else reward[i])
            step["is_first"] = np.bool_(first)
            term = False if first else bool(terminated[i])
            last = term or (False if first else bool(truncated[i]))
            step["is_terminal"], step["is_last"] = np.bool_(term), np.bool_(last)
            for k in self.info_keys:
                if k in info and _valid(info, k, i, self.n):
                    step[k] = np.asarray(info[k][i])
            self.returns[i] = 0.0 if first else self.returns[i] + float(reward[i])
            self.lengths[i] = 0 if first else self.lengths[i] + 1
            stats = None
            if last:
                stats = {"return": float(self.returns[i]), "length": int(self.lengths[i])}
                if "success" in info and _valid(info, "success", i, self.n):
                    stats["success"] = float(np.asarray(info["success"])[i])
            self.first[i], self.last[i] = first, last
            yield i, step, stats

    def policy_obs(self, obs: dict) -> dict:
        return {**obs, "is_first": self.first.copy()}


def _valid(info: dict, key: str, i: int, n: int) -> bool:
    """Vector infos mark which envs set `key` in `_key` (all of them when the mask is absent)."""
    return bool(np.asarray(info.get("_" + key, np.ones(n, bool)))[i])


class Driver:
    """Steps a vector env with a policy; `reset` and `step` return what `StepStream.emit` yields."""

    def __init__(self, envs: gym.vector.VectorEnv, info_keys: tuple[str, ...] = ()):
        self.envs, self.info_keys = envs, info_keys
        self.num_envs = envs.num_envs
        self.action_dim = int(envs.single_action_space.shape[0])
        self.stream = StepStream(self.num_envs, self.action_dim, info_keys)
        self.obs: dict | None = None

    def reset(self, seed: int | None = None) -> list[Emitted]:
        """Reset every env (env i with seed + i; None: unseeded) and start a new stream."""
        self.stream = StepStream(self.num_envs, self.action_dim, self.info_keys)
        self.obs, info = self.envs.reset(seed=seed)
        return list(self.stream.emit(self.obs, None, None, None, None, info))

    def step(self, policy: Policy, truncate: bool = False) -> list[Emitted]:
        """One agent step of every env; `truncate` ends the episodes here (is_last, not terminal)."""
        action = policy(self.stream.policy_obs(self.obs))  # (N, A)
        self.obs, reward, terminated, truncated, info = self.envs.step(action)
        return list(self.stream.emit(self.obs, action, reward, terminated, np.logical_or(truncated, truncate), info))

    def episode(self, policy: Policy, seed: int | None = None,
                max_steps: int | None = None) -> tuple[list[dict], dict]:
        """One episode of a single env from `reset(seed)` until it ends or `max_steps` agent
        steps have run (the last one then counts as truncated). Returns its 1 + T replay steps
        and its stats."""
        if self.num_envs != 1:
            raise ValueError(f"Driver.episode runs one env, this driver has {self.num_envs}")
        steps = [step for _, step, _ in self.reset(seed)]
        while True:
            [(_, step, stats)] = self.step(policy, truncate=max_steps is not None and len(steps) >= max_steps)
            steps.append(step)
            if stats is not None:
                return steps, stats


def single(env: gym.Env) -> gym.vector.VectorEnv:
    """One env as a batch of one (in this process; closing it closes `env`)."""
    return SyncVectorEnv([lambda: env], autoreset_mode=AutoresetMode.NEXT_STEP)


class AgentPolicy:
    """An agent's behaviour (`explore=True`: sampled) or greedy (mean) actor as a driver
    policy over N envs, holding its recurrent state (latent, previous action)."""

    def __init__(self, agent, num_envs: int, explore: bool = True):
        self.agent, self.explore = agent, explore
        self.state = agent.initial_policy_state(num_envs)

    def __call__(self, obs: dict) -> np.ndarray:
        action, self.state = self.agent.policy(obs, self.state, explore=self.explore)
        return action


def uniform(rng, shape: tuple[int, int]) -> Policy:
    """Uniform random actions (N, A) in [-1, 1] from `rng` (a Generator or `np.random`)."""
    return lambda obs: rng.uniform(-1, 1, shape).astype(np.float32)


def zero(shape: tuple[int, int]) -> Policy:
    """a = 0 (N, A) at every step: the autonomous system, its energy conserved on the probes."""
    return lambda obs: np.zeros(shape, np.float32)
