"""The training loop: collect -> replay -> update, with eval, logs, video and checkpoints on
schedules.

`Trainer` owns one run directory (layout and checkpoint payload: `dreamsac.runs`). It builds
its envs and agent with the factories it is given (`envs.from_config`, `Agent`), steps them
with the one policy loop (`driver.Driver`), and acts on `schedules.Every` / `schedules.Ratio`.

Surviving bad days (docs/reliability.md): a non-finite loss or gradient skips that optimiser
step, and `train.max_nonfinite` such updates in a row stop the run naming the replay files
last sampled; a checkpoint is written only from finite weights, on a schedule, at the end and
on SIGTERM / SIGINT, never after an exception; after a signal the run exits with 143 / 130
(`Trainer.interrupted`); a resume rolls metrics and replay back to the checkpoint.

Counting: `step` counts agent (policy) steps summed over environments; environment frames are
step x action repeat (the env's own `repeat`; DreamerV3 reports frames for DMC). `train_ratio`
is replayed steps per agent step, so one update (B x T steps) happens every B*T/train_ratio
agent steps, counted from the step prefill ends and the replay holds one chunk.
"""

from __future__ import annotations

import signal
import time
from pathlib import Path
from typing import Callable

import gymnasium as gym
import numpy as np
import torch
from tqdm.auto import tqdm

from dreamsac import checkpoint as ckpt
from dreamsac import runs
from dreamsac.adaptation import prepare
from dreamsac.agent import Agent, obs_shapes, resolve_device
from dreamsac.config import Config, save_config
from dreamsac.driver import AgentPolicy, Driver, uniform
from dreamsac.envs import action_repeat, from_config
from dreamsac.errors import NonFiniteError
from dreamsac.logger import Logger
from dreamsac.replay import Replay
from dreamsac.rundir import RunLock, abandon_start, check_own_paths, open_run, set_aside_pending, started, starting
from dreamsac.schedules import Every, Ratio
from dreamsac.visualize import prediction_strip, save_png

EnvFactory = Callable[[Config, int, int], gym.vector.VectorEnv]  # (cfg, num_envs, seed) -> envs
AgentFactory = Callable[..., Agent]                                # (obs shapes, action dim, cfg, device)


class Trainer:
    """One training run in `logdir` (fresh, `resume`d, or `overwrite` of an old one).

    `make_envs(cfg, num_envs, seed)` builds the training envs (and, with one env, each
    evaluation's), `make_agent(obs_shapes, action_dim, cfg, device)` the agent; tests pass
    dummies. The loop reads `step`, `updates`, `episodes`, `train_ratio.credit` (checkpointed)
    and `repeat`, the envs' action repeat. `cfg` is taken through `runs.task_config` (a
    pretraining run's `explore.t_anneal: 0` becomes the task's), and config.yaml records that.
    """

    def __init__(self, cfg: Config, logdir: str | Path, resume: bool = False, overwrite: bool = False, *,
                 make_envs: EnvFactory = from_config, make_agent: AgentFactory = Agent):
        self.cfg, self.dir = runs.task_config(cfg), Path(logdir)   # explore.t_anneal: 0 -> the task's
        self.make_envs, self.make_agent = make_envs, make_agent
        check_own_paths(self.dir)                # a planted .lock link is refused, not followed
        self.lock = RunLock(self.dir)            # before anything in the directory is touched
        try:
            with starting():                     # SIGTERM / SIGINT now: undo the start, keep the old run
                self._setup(resume, overwrite)
        except BaseException:
            if not resume and (getattr(self, "_fresh", False) or set_aside_pending(self.dir)):
                abandon_start(self.dir)  # nothing of a failed start stays; an overwritten run comes back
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
        self.envs = self.make_envs(cfg, cfg.env.num_envs, cfg.seed)
        self.repeat = action_repeat(self.envs)   # environment frames per agent step
        space = self.envs.single_observation_space
        self.action_dim = int(self.envs.single_action_space.shape[0])
        self.image_shape = tuple(space["image"].shape)
        self.agent = self.make_agent(obs_shapes(space), self.action_dim, cfg, self.device)
        self.replay = Replay(self.dir / "replay", cfg.replay.capacity, seed=cfg.seed)
        self.step = self.updates = self.episodes = 0
        # fractional updates owed by the train ratio: one per B*T/train_ratio agent steps
        self.train_ratio = Ratio(cfg.replay.batch * cfg.replay.length / cfg.train.train_ratio)
        self.nonfinite_streak = 0
        self.interrupted: int | None = None  # the signal that stopped the run, if any
        if cfg.adapt.mode != "none":  # dreamsac finetune: load, freeze, re-initialise
            prepare(self.agent, cfg, self.dir, load_source=not resume)
        if state is not None:
            self.load(state)
        self.logger = Logger(self.dir, purge_step=self.step + 1 if resume else None)

    # ------------------------------------------------------------------ checkpoints
    @property
    def ckpt_path(self) -> Path:
        return self.dir / "checkpoint.pt"

    def counters(self) -> dict:
        return {"step": self.step, "updates": self.updates, "episodes": self.episodes,
                "credit": self.train_ratio.credit}

    def save(self) -> bool:
        """Checkpoint the run (the previous checkpoint becomes checkpoint.prev.pt). Refuses, and
        says so, when any weight or optimiser state is non-finite: the last good one is kept."""
        state = runs.payload(self.cfg, self.agent, self.counters(), self.replay, saved_at=time.time())
        why = ckpt.nonfinite_message(state)
        if why:
            print(f"dreamsac: not saving a checkpoint at step {self.step}: {why}; {self.ckpt_path} keeps "
                  f"the last good state", flush=True)
            return False
        with ckpt.saving(self.ckpt_path):
            self.replay.save_ongoing()  # the partial files of the episodes the listing counts
            ckpt.save_rotating(self.ckpt_path, state)
        if self._fresh:  # a checkpoint of the new run: the old one set aside by --overwrite goes
            self._started()
        return True

    def _started(self) -> None:
        started(self.dir)
        self._fresh = False

    def load(self, state: dict) -> None:
        c = runs.restore(state, self.cfg, self.agent, self.replay, self.image_shape, self.ckpt_path)
        self.step, self.updates, self.episodes = c["step"], c["updates"], c["episodes"]
        self.train_ratio.credit = c["credit"]

    # ------------------------------------------------------------------ loop
    def run(self) -> dict:
        """Train until `train.steps` or a signal. Returns the last logged row; after SIGTERM or
        SIGINT, `self.interrupted` holds the signal number (the CLI exits 128 + it)."""
        cfg, t = self.cfg, self.cfg.train
        n = cfg.env.num_envs
        stop: dict = {"signal": None}

        def on_signal(signum, _frame):
            if stop["signal"] is not None and signum == signal.SIGINT:
                raise KeyboardInterrupt  # a second Ctrl-C: stop now, without a checkpoint
            stop["signal"] = signum

        old = {s: signal.signal(s, on_signal) for s in (signal.SIGTERM, signal.SIGINT)}
        bar = _progress(t.progress, t.steps, self.step)
        evals, videos, logs, saves = (Every(every, self.step) for every in
                                      (t.eval_every, t.video_every, t.log_every, t.save_every))
        summary: dict = {}
        clean = False
        try:
            driver = Driver(self.envs)
            self._record(driver.reset(seed=cfg.seed + self.step))
            behavior = AgentPolicy(self.agent, n)
            noise = uniform(np.random, (n, self.action_dim))
            since = self._since()
            while self.step < t.steps and stop["signal"] is None:
                policy = noise if self.step < t.prefill or self.agent.random_behavior else behavior
                self._record(driver.step(policy))
                self.step += n
                bar.update(n)
                if self.step >= t.prefill and len(self.replay) >= cfg.replay.length:
                    for _ in range(self.train_ratio(n)):
                        self._update()
                if evals(self.step):
                    self.logger.add(self.evaluate(t.eval_episodes))
                if videos(self.step):
                    self.write_predictions()
                if logs(self.step):
                    summary = self._log(since, bar)
                    since = self._since()
                if saves(self.step):
                    self.save()
            if t.eval_every and self.step >= t.steps and evals.last != self.step and stop["signal"] is None:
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
                    if self.step > since["step"]:
                        summary = self._log(since, bar)
                    self.write_predictions()
            finally:
                self.close()
        return summary

    def _record(self, emitted) -> None:
        """Replay steps into the replay, finished episodes into the counters and the log."""
        for i, step, stats in emitted:
            self.replay.add(step, i)
            if stats:
                self.episodes += 1
                self.logger.add({f"episode/{k}": v for k, v in stats.items()})

    def _update(self) -> None:
        """One agent update on a replay batch, with the non-finite guard's bookkeeping."""
        batch = self.replay.sample(self.cfg.replay.batch, self.cfg.replay.length)
        metrics = self.agent.train_step(batch, self.step)
        self.logger.add(metrics)
        self.updates += 1
        if self._fresh:  # the new run's first update: an old run set aside by --overwrite goes now
            self._started()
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

    def _since(self) -> dict:
        return {"time": time.time(), "step": self.step, "updates": self.updates}

    def _log(self, last: dict, bar) -> dict:
        dt = max(time.time() - last["time"], 1e-9)
        extra = {"perf/env_steps_per_s": (self.step - last["step"]) / dt,
                 "perf/env_frames_per_s": (self.step - last["step"]) * self.repeat / dt,
                 "perf/updates_per_s": (self.updates - last["updates"]) / dt,
                 "progress/updates": self.updates, "progress/episodes": self.episodes,
                 "progress/replay_steps": len(self.replay)}
        row = self.logger.write(self.step, extra)
        if "episode/return" in row:
            bar.set_postfix(ret=f"{row['episode/return']:.1f}", upd=self.updates, refresh=False)
        return row

    # ------------------------------------------------------------------ evaluation
    def evaluate(self, episodes: int) -> dict[str, float]:
        """Greedy (mean-action) episodes in a separate environment."""
        envs = self.make_envs(self.cfg, 1, self.cfg.seed + 10_000 + self.episodes)
        try:
            driver = Driver(envs)
            stats = [driver.episode(AgentPolicy(self.agent, 1, explore=False))[1] for _ in range(episodes)]
        finally:
            envs.close()
        returns = [s["return"] for s in stats]
        successes = [s["success"] for s in stats if "success" in s]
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


def _progress(enabled: bool, total: int, initial: int) -> tqdm:
    return tqdm(total=total, initial=initial, disable=not enabled, unit="step", dynamic_ncols=True,
                desc="train")
