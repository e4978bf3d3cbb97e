"""The training loop with a dummy env and a dummy agent (seconds): step counting, the train
ratio, the eval / save / log schedules, resume, signals and the non-finite stop; plus the
driver's replay steps and the schedules on their own."""

from __future__ import annotations

import functools
import json
import os
import signal
from types import SimpleNamespace

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium.vector import AutoresetMode, SyncVectorEnv

from dreamsac import checkpoint as ckpt
from dreamsac.config import load_config
from dreamsac.driver import Driver, single, uniform
from dreamsac.envs import action_repeat
from dreamsac.errors import NonFiniteError
from dreamsac.evaluation.evaluate import EvalOptions, collect
from dreamsac.schedules import Every, Ratio
from dreamsac.train import Trainer

LENGTH, REPEAT, A = 6, 3, 2  # dummy episodes: LENGTH agent steps of reward 1, action repeat 3


class DummyEnv(gym.Env):
    """8x8 frames that count the steps since reset; reward 1 per step; truncated after LENGTH."""

    observation_space = gym.spaces.Dict({"image": gym.spaces.Box(0, 255, (8, 8, 3), np.uint8)})
    action_space = gym.spaces.Box(-1.0, 1.0, (A,), np.float32)
    repeat = REPEAT

    def __init__(self, seed: int = 0):
        self.t = 0

    def _obs(self):
        return {"image": np.full((8, 8, 3), self.t, np.uint8)}

    def reset(self, *, seed=None, options=None):
        self.t = 0
        return self._obs(), {"energy": 0.0}

    def step(self, action):
        self.t += 1
        return self._obs(), 1.0, False, self.t >= LENGTH, {"energy": float(self.t)}


def dummy_envs(cfg, num_envs: int, seed: int) -> gym.vector.VectorEnv:
    return SyncVectorEnv([functools.partial(DummyEnv, seed + i) for i in range(num_envs)],
                         autoreset_mode=AutoresetMode.NEXT_STEP)


class DummyAgent(torch.nn.Module):
    """Acts with zeros and records what the trainer asks of it."""

    random_behavior = False

    def __init__(self, obs_shapes, action_dim, cfg, device):
        super().__init__()
        self.w = torch.nn.Parameter(torch.zeros(1))
        self.opt = torch.optim.SGD([self.w], lr=0.1)
        self.action_dim = action_dim
        self.acted, self.updated_at, self.nonfinite = [], [], False
        self.wm = SimpleNamespace(vector_keys=[])    # collect() reads agent.wm.vector_keys
        self.on_update = None

    def optimizers(self):
        return {"opt": self.opt}

    def initial_policy_state(self, n):
        return None

    def policy(self, obs, state, explore=True):
        self.acted.append((explore, obs["is_first"].tolist()))
        return np.zeros((len(obs["is_first"]), self.action_dim), np.float32), state

    def train_step(self, batch, step):
        assert batch["image"].shape[:2] == (2, 4)     # replay.batch x replay.length
        self.updated_at.append(step)
        if self.on_update:
            self.on_update(len(self.updated_at))
        return {"wm/loss": 1.0, "train/nonfinite": float(self.nonfinite)}


def config(*sets):
    # B x T / train_ratio = 2 * 4 / 3 agent steps per update: 0.75 updates per batch step of 2 envs
    return load_config(["tiny"], ["train.progress=false", "threads=1", "env.num_envs=2", "replay.batch=2",
                                  "replay.length=4", "train.train_ratio=3", "train.prefill=10", "train.log_every=10",
                                  "train.eval_every=10", "train.eval_episodes=2", "train.save_every=15",
                                  "train.video_every=0", *sets])


def trainer(cfg, logdir, **kw):
    t = Trainer(cfg, logdir, make_envs=dummy_envs, make_agent=DummyAgent, **kw)
    t.evaluated, t.saved = [], []
    evaluate, save = t.evaluate, t.save
    t.evaluate = lambda episodes: t.evaluated.append(t.step) or evaluate(episodes)
    t.save = lambda: t.saved.append(t.step) or save()
    return t


def rows(logdir):
    return [json.loads(line) for line in (logdir / "metrics.jsonl").read_text().splitlines()]


def test_loop_counts_steps_updates_and_keeps_its_schedules(tmp_path):
    t = trainer(config("train.steps=38"), tmp_path)
    assert t.repeat == REPEAT                                   # the env's own action repeat
    t.run()
    assert t.step == 38 and t.replay.total_added == 38 + 2     # + each env's first observation
    # updates: from step 10 (prefill) on, 0.75 per batch step of 2 envs: 16 batch steps of 2
    gated = [s for s in range(2, 39, 2) if s >= 10]
    expected = [s for j, s in enumerate(gated, 1) for _ in range(int(0.75 * j) - int(0.75 * (j - 1)))]
    assert t.agent.updated_at == expected and t.updates == int(0.75 * len(gated)) == 11
    assert sum(explore for explore, _ in t.agent.acted) == len(gated) - 1   # random actions before step 10
    assert t.evaluated == [10, 20, 30, 38]                       # every 10, then once at the end
    assert t.saved == [16, 32, 38]                               # every >= 15 steps, then at the end
    log = rows(tmp_path)
    assert [r["step"] for r in log] == [10, 20, 30, 38]
    assert all(r["eval/return_mean"] == LENGTH and r["eval/episodes"] == 2 for r in log)
    assert log[-1]["perf/env_frames_per_s"] == pytest.approx(REPEAT * log[-1]["perf/env_steps_per_s"])
    # each env's episodes end at its steps 6, 13, ...: LENGTH agent steps plus one autoreset step
    assert t.episodes == 2 * len([6, 13]) and "episode/return" not in log[0]
    assert log[1]["episode/return"] == LENGTH and log[1]["episode/length"] == LENGTH
    state = ckpt.load_checkpoint(tmp_path / "checkpoint.pt")
    assert state["counters"] == {"step": 38, "updates": 11, "episodes": 4, "credit": 0.25}
    assert list(state) == ["format", "method", "config", "explore", "agent", "optimizers", "counters", "rng",
                           "replay", "checksum"]
    assert state["checksum"] == ckpt.payload_checksum(state)


def test_resume_carries_the_fractional_update_credit(tmp_path):
    trainer(config("train.steps=38"), tmp_path).run()
    t = trainer(config("train.steps=46"), tmp_path, resume=True)
    assert t.step == 38 and t.train_ratio.credit == 0.25
    t.run()
    assert t.updates == int(0.75 * (len(range(10, 47, 2)))) == 14   # 0.25 + 4 x 0.75 = 3.25 -> 3 more
    assert t.evaluated == [46] and t.saved == [46]                  # schedules count from the resumed step


def test_a_signal_checkpoints_and_stops_after_that_step(tmp_path):
    t = trainer(config("train.steps=1000", "train.eval_every=0", "train.save_every=0"), tmp_path)
    t.agent.on_update = lambda k: k == 3 and os.kill(os.getpid(), signal.SIGTERM)   # the 3rd: at step 16
    t.run()
    assert t.interrupted == signal.SIGTERM and t.step == 16 and t.saved == [16]
    assert ckpt.load_checkpoint(tmp_path / "checkpoint.pt")["counters"]["step"] == 16


def test_a_nonfinite_streak_stops_without_a_checkpoint(tmp_path):
    t = trainer(config("train.steps=1000", "train.max_nonfinite=2", "train.save_every=0"), tmp_path)
    t.agent.nonfinite = True
    with pytest.raises(NonFiniteError, match="2 updates in a row"):
        t.run()
    assert t.saved == [] and not (tmp_path / "checkpoint.pt").exists()


# ----------------------------------------------------------------------------- driver
def test_steps_follow_the_replay_layout_across_an_autoreset():
    driver = Driver(dummy_envs(None, 1, 0), info_keys=("energy",))
    first = driver.reset(seed=0)
    seen = []
    emitted = [driver.step(lambda obs: seen.append(obs["is_first"][0]) or np.ones((1, A), np.float32))
               for _ in range(LENGTH + 2)]
    steps = [s for _, s, _ in first] + [s for e in emitted for _, s, _ in e]
    assert [bool(s["is_first"]) for s in steps] == [True] + [False] * LENGTH + [True, False]
    assert [bool(s["is_last"]) for s in steps] == [False] * LENGTH + [True, False, False]
    assert [float(s["reward"]) for s in steps] == [0.0] + [1.0] * LENGTH + [0.0, 1.0]
    assert steps[0]["action"].tolist() == [0.0, 0.0] and steps[1]["action"].tolist() == [1.0, 1.0]
    assert steps[LENGTH + 1]["action"].tolist() == [0.0, 0.0]           # the autoreset step: no action
    assert [float(s["energy"]) for s in steps[:3]] == [0.0, 1.0, 2.0]   # info keys copied
    stats = [st for e in emitted for _, _, st in e if st]
    assert stats == [{"return": LENGTH, "length": LENGTH}]
    # the policy is told is_first on exactly the replay steps that have it: the reset observations
    assert seen == [bool(s["is_first"]) for s in steps[:LENGTH + 2]] == [True] + [False] * LENGTH + [True]


def test_episode_resets_with_its_seed_and_truncates_at_max_steps():
    driver = Driver(single(DummyEnv()))
    steps, stats = driver.episode(uniform(np.random.default_rng(0), (1, A)), seed=3, max_steps=4)
    assert len(steps) == 5 and stats == {"return": 4.0, "length": 4}
    assert bool(steps[-1]["is_last"]) and not bool(steps[-1]["is_terminal"])
    steps, stats = driver.episode(uniform(np.random.default_rng(0), (1, A)))
    assert len(steps) == LENGTH + 1 and stats["length"] == LENGTH
    assert action_repeat(driver.envs) == action_repeat(DummyEnv()) == REPEAT


def test_collect_returns_frames_actions_and_energy():
    agent = DummyAgent(None, A, None, "cpu")
    eps = collect(DummyEnv(), agent, EvalOptions(episodes=2, max_steps=4, policy="agent"))
    assert [ep["image"].shape for ep in eps] == [(5, 8, 8, 3)] * 2 and eps[0]["action"].shape == (4, A)
    assert eps[0]["energy"].tolist() == [0, 1, 2, 3, 4]
    assert [explore for explore, _ in agent.acted] == [True] * 8


# ----------------------------------------------------------------------------- schedules
def test_every_counts_from_its_last_firing_and_zero_never_fires():
    every = Every(10, start=5)
    assert [s for s in range(0, 40, 3) if every(s)] == [15, 27, 39]
    assert every.last == 39
    never = Every(0)
    assert not any(never(s) for s in range(100))


def test_ratio_carries_fractions():
    ratio = Ratio(8 / 3)
    assert [ratio(2) for _ in range(8)] == [0, 1, 1, 1, 0, 1, 1, 1] and ratio.credit == 0.0
    assert Ratio(0.5)(2) == 4
    with pytest.raises(ValueError):
        Ratio(0)
