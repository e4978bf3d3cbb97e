"""The interaction and training loop: collect -> replay -> update, with eval, logs, checkpoints.

A run directory holds everything a run makes:
    config.yaml        the resolved configuration (a resumed run reads it back)
    checkpoint.pt      models, optimisers, normaliser, counters, RNG and replay state (atomic);
                       checkpoint.prev.pt the one before it (resume falls back to it)
    metrics.jsonl      one JSON object per log step; tb/ the same for TensorBoard
    replay/            episodes as .npz (ongoing ones as .partial.npz at each checkpoint)
    predictions/       open-loop prediction strips (truth / prediction / error)
    .lock              held by the one process that runs in the directory (`rundir.RunLock`)

Surviving bad days (docs/reliability.md): a non-finite loss or gradient skips that optimiser
step, and `train.max_nonfinite` such updates in a row stop the run naming the replay files
last sampled; a checkpoint is written only from finite weights, on a schedule, at the end and
on SIGTERM / SIGINT, never after an exception; after a signal the run exits with 143 / 130
(`Trainer.interrupted`); a resume rolls metrics and replay back to the checkpoint.

Counting: `step` counts agent (policy) steps summed over environments; environment frames are
step x action repeat (DreamerV3 reports frames for DMC). `train_ratio` is replayed steps per
agent step, so one update (B x T steps) happens every B*T/train_ratio agent steps.
"""

from __future__ import annotations

import signal
import time
from pathlib import Path

import numpy as np
import torch

from dreamsac import checkpoint as ckpt
from dreamsac.agent import Agent, load_optimizer_state, obs_shapes, resolve_device
from dreamsac.config import Config, save_config
from dreamsac.envs import make_env, make_vector_env
from dreamsac.logger import Logger
from dreamsac.replay import Replay
from dreamsac.rundir import NonFiniteError, RunError, RunLock, clear_run, open_run
from dreamsac.visualize import prediction_strip, save_png


def env_kwargs(cfg: Config) -> dict:
    e = cfg.env
    kw = dict(size=e.size, repeat=e.repeat or None, time_limit=e.time_limit or None, shadows=e.shadows)
    if e.name.startswith("fetch:"):
        kw["reward_type"] = e.reward_type
    if e.variant:
        kw.update(variant=e.variant, split=e.split)
    return kw


class Stream:
    """Turns a vector env's batched steps into per-environment replay steps (DreamerV3 layout).

    With NEXT_STEP autoreset, the step after an episode's last one returns the reset
    observation of that env: it becomes an `is_first` step with zero action and reward.
    """

    def __init__(self, num_envs: int, action_dim: int):
        self.n, self.a = num_envs, action_dim
        self.last = np.ones(num_envs, bool)   # the next observation of each env starts an episode
        self.returns = np.zeros(num_envs)
        self.lengths = np.zeros(num_envs, int)

    def steps(self, obs: dict, action: np.ndarray | None, reward, terminated, truncated, info):
        """Yield (env index, replay step, finished-episode stats or None)."""
        for i in range(self.n):
            first = bool(self.last[i])
            step = {k: np.asarray(v[i]) for k, v in obs.items()}
            step["action"] = np.zeros(self.a, np.float32) if first or action is None else action[i].astype(np.float32)
            step["reward"] = np.float32(0.0 if first else reward[i])
            step["is_first"] = np.bool_(first)
            term = False if first else bool(terminated[i])
            last = term or (False if first else bool(truncated[i]))
            step["is_terminal"], step["is_last"] = np.bool_(term), np.bool_(last)
            self.returns[i] = 0.0 if first else self.returns[i] + step["reward"]
            self.lengths[i] = 0 if first else self.lengths[i] + 1
            stats = None
            if last:
                stats = {"return": float(self.returns[i]), "length": int(self.lengths[i])}
                if "success" in info and np.asarray(info.get("_success", np.ones(self.n, bool)))[i]:
                    stats["success"] = float(np.asarray(info["success"])[i])
            self.last[i] = last
            yield i, step, stats

    def policy_obs(self, obs: dict) -> dict:
        return {**obs, "is_first": self.last.copy()}


class Trainer:
    def __init__(self, cfg: Config, logdir: str | Path, resume: bool = False, overwrite: bool = False):
        self.cfg, self.dir = cfg, Path(logdir)
        self.lock = RunLock(self.dir)            # before anything in the directory is touched
        try:
            self._setup(resume, overwrite)
        except BaseException:
            if not resume and getattr(self, "_fresh", False):
                clear_run(self.dir)  # a fresh run that could not start leaves nothing to refuse later
            if hasattr(self, "envs"):
                self.envs.close()
            self.lock.release()
            raise

    def _setup(self, resume: bool, overwrite: bool) -> None:
        cfg = self.cfg
        state, self.resumed_from = open_run(self.dir, resume, overwrite)
        self._fresh = state is None
        save_config(cfg, self.dir / "config.yaml")
        if cfg.threads:
            torch.set_num_threads(cfg.threads)
        np.random.seed(cfg.seed)
        torch.manual_seed(cfg.seed)
        self.device = resolve_device(cfg.device)
        e = cfg.env
        self.envs = make_vector_env(e.name, e.num_envs, seed=cfg.seed, **env_kwargs(cfg))
        space = self.envs.single_observation_space
        self.action_dim = int(self.envs.single_action_space.shape[0])
        self.image_shape = tuple(space["image"].shape)
        self.agent = Agent(obs_shapes(space), self.action_dim, cfg, self.device)
        self.replay = Replay(self.dir / "replay", cfg.replay.capacity, seed=cfg.seed)
        self.step = self.updates = self.episodes = 0
        self.credit = 0.0  # fractional updates owed by the train ratio
        self.nonfinite_streak = 0
        self.interrupted: int | None = None  # the signal that stopped the run, if any
        if cfg.adapt.mode != "none":  # dreamsac finetune: load, freeze, re-initialise
            from dreamsac.adaptation import prepare

            prepare(self.agent, cfg, self.dir, load_source=not resume)
        if state is not None:
            self.load(state)
        self.logger = Logger(self.dir, purge_step=self.step + 1 if resume else None)

    # ------------------------------------------------------------------ checkpoints
    @property
    def ckpt_path(self) -> Path:
        return self.dir / "checkpoint.pt"

    def save(self) -> bool:
        """Checkpoint the run (the previous checkpoint becomes checkpoint.prev.pt). Refuses, and
        says so, when any weight or optimiser state is non-finite: the last good one is kept."""
        saved_at = time.time()
        state = {
            "format": "dreamsac-1", "method": self.cfg.method, "config": self.cfg.to_dict(),
            "explore": self.cfg.explore.kind,
            "agent": self.agent.state_dict(),
            "optimizers": {k: o.state_dict() for k, o in self.agent.optimizers().items()},
            "counters": {"step": self.step, "updates": self.updates, "episodes": self.episodes,
                         "credit": self.credit},
            "rng": ckpt.rng_state(),
            "replay": {"rng": self.replay.rng.bit_generator.state, "total_added": self.replay.total_added,
                       "episodes": self.replay.listing(), "saved_at": saved_at},
        }
        why = ckpt.nonfinite_message(state)
        if why:
            print(f"dreamsac: not saving a checkpoint at step {self.step}: {why}; {self.ckpt_path} keeps "
                  f"the last good state", flush=True)
            return False
        self.replay.save_ongoing()  # the partial files of the episodes the listing counts
        ckpt.save_rotating(self.ckpt_path, state)
        return True

    def load(self, state: dict) -> None:
        if state.get("method") != self.cfg.method:
            raise RunError(f"checkpoint {self.ckpt_path} is of method '{state.get('method')}', "
                           f"the config says '{self.cfg.method}'")
        try:
            self.agent.load_state_dict(state["agent"])
        except RuntimeError as err:
            raise RunError(f"checkpoint {self.ckpt_path} does not fit this model "
                           f"(was the config changed?): {str(err).splitlines()[0]}") from err
        for name, opt in self.agent.optimizers().items():
            load_optimizer_state(opt, state["optimizers"][name])
        c = state["counters"]
        self.step, self.updates, self.episodes, self.credit = c["step"], c["updates"], c["episodes"], c["credit"]
        ckpt.set_rng_state(state["rng"])
        r = state["replay"]
        self.replay.load(r.get("episodes"), r.get("saved_at"), self.image_shape)
        self.replay.rng.bit_generator.state = r["rng"]
        self.replay.total_added = r["total_added"]

    # ------------------------------------------------------------------ loop
    def run(self) -> dict:
        """Train until `train.steps` or a signal. Returns the last logged row; after SIGTERM or
        SIGINT, `self.interrupted` holds the signal number (the CLI exits 128 + it)."""
        cfg, t = self.cfg, self.cfg.train
        stop: dict = {"signal": None}

        def on_signal(signum, _frame):
            if stop["signal"] is not None and signum == signal.SIGINT:
                raise KeyboardInterrupt  # a second Ctrl-C: stop now, without a checkpoint
            stop["signal"] = signum

        old = {s: signal.signal(s, on_signal) for s in (signal.SIGTERM, signal.SIGINT)}
        bar = _progress(t.progress, t.steps, self.step)
        summary: dict = {}
        clean = False
        try:
            stream = Stream(cfg.env.num_envs, self.action_dim)
            obs, _ = self.envs.reset(seed=cfg.seed + self.step)
            for i, step, _ in stream.steps(obs, None, None, None, None, {}):
                self.replay.add(step, i)
            policy_state = self.agent.initial_policy_state(cfg.env.num_envs)
            per_update = cfg.replay.batch * cfg.replay.length / t.train_ratio  # agent steps per update
            last_log = {"time": time.time(), "step": self.step, "updates": self.updates}
            last_eval = last_save = last_video = self.step
            while self.step < t.steps and stop["signal"] is None:
                if self.step < t.prefill or self.agent.random_behavior:
                    action = np.random.uniform(-1, 1, (cfg.env.num_envs, self.action_dim)).astype(np.float32)
                else:
                    action, policy_state = self.agent.policy(stream.policy_obs(obs), policy_state)
                obs, reward, terminated, truncated, info = self.envs.step(action)
                for i, step, stats in stream.steps(obs, action, reward, terminated, truncated, info):
                    self.replay.add(step, i)
                    if stats:
                        self.episodes += 1
                        self.logger.add({f"episode/{k}": v for k, v in stats.items()})
                self.step += cfg.env.num_envs
                bar.update(cfg.env.num_envs)

                if self.step >= t.prefill and len(self.replay) >= cfg.replay.length:
                    self.credit += cfg.env.num_envs / per_update
                    while self.credit >= 1.0:
                        self._update()
                        self.credit -= 1.0

                if t.eval_every and self.step - last_eval >= t.eval_every:
                    last_eval = self.step
                    self.logger.add(self.evaluate(t.eval_episodes))
                if t.video_every and self.step - last_video >= t.video_every:
                    last_video = self.step
                    self.write_predictions()
                if self.step - last_log["step"] >= t.log_every:
                    summary = self._log(last_log, bar)
                    last_log = {"time": time.time(), "step": self.step, "updates": self.updates}
                if t.save_every and self.step - last_save >= t.save_every:
                    last_save = self.step
                    self.save()
            if t.eval_every and self.step >= t.steps and last_eval != self.step and stop["signal"] is None:
                self.logger.add(self.evaluate(t.eval_episodes))  # once more at the end
            clean = True
        finally:
            for s, handler in old.items():
                signal.signal(s, handler)
            bar.close()
            try:
                if clean:  # a finished run or a signal: checkpoint; after an exception: keep the last one
                    self.interrupted = stop["signal"]
                    self.save()
                    if self.step > last_log["step"]:
                        summary = self._log(last_log, bar)
                    self.write_predictions()
            finally:
                self.close()
        return summary

    def _update(self) -> None:
        """One agent update on a replay batch, with the non-finite guard's bookkeeping."""
        batch = self.replay.sample(self.cfg.replay.batch, self.cfg.replay.length)
        metrics = self.agent.train_step(batch, self.step)
        self.logger.add(metrics)
        self.updates += 1
        if metrics.get("train/nonfinite", 0.0) > 0:
            self.nonfinite_streak += 1
            limit = self.cfg.train.max_nonfinite
            if limit and self.nonfinite_streak >= limit:
                files = self.replay.files(self.replay.last_sampled)
                raise NonFiniteError(
                    f"{self.nonfinite_streak} updates in a row had a non-finite loss or gradient (skipped); "
                    f"the run stops at step {self.step} without overwriting {self.ckpt_path}. The last batch "
                    f"came from {', '.join(files[:5]) or 'episodes not yet on disk'}"
                    f"{' and more' if len(files) > 5 else ''}: check those files, the learning rates and "
                    f"dreamsac.dt, then resume")
        else:
            self.nonfinite_streak = 0

    def _log(self, last: dict, bar) -> dict:
        dt = max(time.time() - last["time"], 1e-9)
        extra = {"perf/env_steps_per_s": (self.step - last["step"]) / dt,
                 "perf/env_frames_per_s": (self.step - last["step"]) * self._repeat() / dt,
                 "perf/updates_per_s": (self.updates - last["updates"]) / dt,
                 "progress/updates": self.updates, "progress/episodes": self.episodes,
                 "progress/replay_steps": len(self.replay)}
        row = self.logger.write(self.step, extra)
        if "episode/return" in row:
            bar.set_postfix(ret=f"{row['episode/return']:.1f}", upd=self.updates, refresh=False)
        return row

    def _repeat(self) -> int:
        return getattr(self.envs, "repeat", None) or self.cfg.env.repeat or (2 if self.cfg.env.name.startswith("dmc:") else 1)

    # ------------------------------------------------------------------ evaluation
    def evaluate(self, episodes: int) -> dict[str, float]:
        """Greedy (mean-action) episodes in a separate environment."""
        env = make_env(self.cfg.env.name, seed=self.cfg.seed + 10_000 + self.episodes, **env_kwargs(self.cfg))
        returns, successes = [], []
        try:
            for _ in range(episodes):
                obs, _ = env.reset()
                state = self.agent.initial_policy_state(1)
                first, done, total, info = True, False, 0.0, {}
                while not done:
                    batch = {k: np.asarray(v)[None] for k, v in obs.items()}
                    batch["is_first"] = np.array([first])
                    action, state = self.agent.policy(batch, state, explore=False)
                    obs, reward, terminated, truncated, info = env.step(action[0])
                    total += float(reward)
                    first, done = False, terminated or truncated
                returns.append(total)
                if "success" in info:
                    successes.append(float(info["success"]))
        finally:
            env.close()
        out = {"eval/return_mean": float(np.mean(returns)), "eval/return_std": float(np.std(returns)),
               "eval/episodes": float(len(returns))}
        if successes:
            out["eval/success_rate"] = float(np.mean(successes))
        return out

    def write_predictions(self, samples: int = 4, context: int = 5) -> Path | None:
        """Open-loop prediction strip of replayed chunks: rows truth / prediction / error."""
        length = min(self.cfg.replay.length, 32)
        if len(self.replay) < length or length <= context:
            return None
        batch = self.agent.to_torch(self.replay.sample(samples, length))
        with self.agent.autocast():
            pred = self.agent.wm.predict_video(batch, context)
        strip = prediction_strip(batch["image"].cpu().numpy(), pred.float().cpu().numpy(), context)
        path = self.dir / "predictions" / f"step_{self.step:08d}.png"
        save_png(path, strip)
        self.logger.image("predictions", strip, self.step)
        return path

    def close(self) -> None:
        """Close the environments (quietly: after a signal their workers may be gone already),
        the logger and the run lock."""
        try:
            self.envs.close()
        except (BrokenPipeError, EOFError, ConnectionError, OSError):
            pass
        self.logger.close()
        self.lock.release()


def load_run(run: str | Path, fresh: bool = False):
    """Rebuild a run's agent from RUN/config.yaml and RUN/checkpoint.pt (for scripts).

    Returns (cfg, agent in eval mode on CPU, counters). `fresh=True` skips loading the
    weights: the same architecture at its initialisation, as a reference.
    """
    from dreamsac.config import load_saved

    run = Path(run)
    cfg = load_saved(run / "config.yaml")
    env = make_env(cfg.env.name, **env_kwargs(cfg))
    obs, action_dim = obs_shapes(env.observation_space), int(env.action_space.shape[0])
    env.close()
    state = ckpt.load_checkpoint(run / "checkpoint.pt")
    torch.manual_seed(cfg.seed)
    agent = Agent(obs, action_dim, cfg, "cpu")
    if not fresh:
        agent.load_state_dict(state["agent"])
    return cfg, agent.eval(), state["counters"]


def _progress(enabled: bool, total: int, initial: int):
    from tqdm.auto import tqdm

    return tqdm(total=total, initial=initial, disable=not enabled, unit="step", dynamic_ncols=True,
                desc="train")
