"""Offline world models: fixed datasets, and world-model training on them alone.

    dreamsac collect --env probe:pendulum --episodes 40 --out data/pendulum_random --seed 0
    dreamsac fit --data data/pendulum_random --env probe:pendulum --method dreamsac \\
        --logdir runs/fit_sac --preset tiny --set train.updates=600

`collect` writes episodes of one environment to a folder in the replay format (one
`<id>.npz` per episode, the true state kept as `state` on the probes), acting with a
uniform-random policy, with a = 0 at every step (`--policy zero`: autonomous dynamics, energy
conserved on the probes, like HGN's data) or with a pretrained run's behaviour (`--policy RUN`,
e.g. the symmetry explorer), from a fixed seed; `dataset.json` beside the episodes records how
(env, policy, seed, counts, make_env keywords and, on the probes, the resolved env settings). `fit` trains a method's world model on such a folder
with no environment and no actor-critic: every method sees the same data, and an update
costs the world model alone. `fit` builds only the world model and its optimiser
(`WorldModelLearner`) and saves only their state (the agent's `wm.*` keys and `wm_opt`).

Counting: `fit` runs `train.updates` world-model updates; `train.log_every`, `train.save_every`
and `train.curve_every` count updates too. `train.updates: 0` (the default) means `train.steps`:
that is what a fit counted before `train.updates` existed, so a run directory fitted then (its
config.yaml has `train.steps` and no `train.updates`) resumes to the same number, and
`--resume --set train.steps=N` still extends it (`fit_updates`).

`fit --from RUN --mode finetune|finetune-h` adapts a fitted (or trained) world model offline,
with the freezing of `dreamsac finetune` (docs/adaptation.md), e.g. to a dataset of the
`gravity` variant. With `train.curve_every` > 0, every that many updates (and at update 0) the
model is scored on fresh episodes of the config's env (variant and split included) and one row
is appended to `LOGDIR/curve.jsonl`: foreground MSE, probe position error and state read-out
error at horizons 16 and 50 (`ProgressScores`). The run directory is an ordinary one
(`config.yaml`, `checkpoint.pt`, `metrics.jsonl`), so `dreamsac evaluate` scores it; the
data folder is only read. Resume, signals, the lock and the non-finite guard work as in
`dreamsac train` (docs/reliability.md).
"""

from __future__ import annotations

import json
import shutil
import signal
import time
from pathlib import Path

import numpy as np
import torch

from dreamsac import checkpoint as ckpt
from dreamsac.adaptation import prepare
from dreamsac.agent import WorldModelLearner, resolve_device
from dreamsac.config import Config, save_config
from dreamsac.driver import AgentPolicy, Driver, single, uniform, zero
from dreamsac.envs import env_kwargs, make_env
from dreamsac.errors import ConfigError, NonFiniteError
from dreamsac.evaluation import evaluate as E
from dreamsac.logger import Logger
from dreamsac.optim import load_optimizer_state
from dreamsac.replay import KEYS, Replay, ReplayError, read_episode, windows
from dreamsac.rundir import (RunError, RunLock, abandon_start, check_own_paths, open_run, set_aside_pending,
                             started, starting)
from dreamsac.runs import load_run


def data_shapes(data_dir: Path) -> tuple[dict[str, tuple], int]:
    """Observation shapes and action size of a dataset folder, from its first episode."""
    files = sorted(Path(data_dir).glob("*.npz"))
    if not files:
        raise ReplayError(f"{data_dir} holds no episodes (*.npz); make one with `dreamsac collect`")
    steps = read_episode(files[0])
    obs = {"image": tuple(steps["image"].shape[1:])}
    obs.update({k: tuple(v.shape[1:]) for k, v in steps.items()
                if k not in (*KEYS, "is_last", "state") and v.ndim == 2})
    return obs, int(steps["action"].shape[-1])


def dataset_meta(data_dir: Path) -> dict | None:
    """A dataset folder's dataset.json, as the collector wrote it (None: the folder has none,
    e.g. episodes copied from a run's replay/). A file that is not JSON is one clear error."""
    file = Path(data_dir) / DATASET_META
    if not file.is_file():
        return None
    try:
        meta = json.loads(file.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise ReplayError(f"{file} is not valid JSON ({e}); rewrite the folder with `dreamsac collect`") from None
    return meta if isinstance(meta, dict) else {}


def dataset_env(data_dir: Path) -> str | None:
    """The env a dataset folder was collected from, as its dataset.json records it (None: the
    folder has none). A file that is not the collector's JSON is one clear error."""
    meta = dataset_meta(data_dir)
    if meta is None:
        return None
    env = meta.get("env")
    if not isinstance(env, str):
        raise ReplayError(f"{file} names no env (a string under \"env\"); rewrite the folder with `dreamsac collect`")
    return env


def dataset_policy(data_dir: Path) -> str | None:
    """The policy a dataset folder was collected with, as its dataset.json records it: random,
    zero, or a run directory's path (None: no readable record)."""
    try:
        meta = dataset_meta(data_dir) or {}
    except ReplayError:
        return None
    policy = meta.get("policy")
    return policy if isinstance(policy, str) else None


def fit_updates(cfg: Config) -> int:
    """The world-model updates a fit runs: `train.updates`, or `train.steps` where it is 0 (a
    run directory fitted before `train.updates` existed counted those)."""
    t = cfg.train
    if t.updates < 0:
        raise ConfigError(f"'train.updates' must be >= 0 (0: train.steps), got {t.updates}; "
                          f"set it with --set train.updates=...")
    return t.updates or t.steps


def fit(cfg: Config, data_dir: str | Path, logdir: str | Path, resume: bool = False,
        overwrite: bool = False) -> dict:
    """Train cfg's world model on the episodes in `data_dir` for `fit_updates(cfg)` updates.
    Returns the last logged row, plus "interrupted" (a signal number) when a signal stopped it."""
    data_dir, logdir = Path(data_dir), Path(logdir)
    total = fit_updates(cfg)
    obs, action_dim = data_shapes(data_dir)  # the data is checked before the run directory is touched
    if obs["image"][0] != cfg.env.size:
        raise RunError(f"{data_dir} holds {obs['image'][0]}x{obs['image'][1]} images; set env.size={obs['image'][0]}")
    source = dataset_env(data_dir)
    if source is not None and source != cfg.env.name:  # evaluate would score the fit on another env
        raise RunError(f"{data_dir / DATASET_META}: the episodes come from {source}, but env.name is "
                       f"{cfg.env.name}; give --env {source}")
    check_own_paths(logdir)
    with RunLock(logdir):
        fresh = False
        try:
            with starting():  # a failed or stopped start is undone; an overwritten run comes back
                state, _ = open_run(logdir, resume, overwrite)  # the checkpoint's step counts updates here
                fresh = state is None
                model, replay, updates = _start_fit(cfg, data_dir, logdir, state, obs, action_dim)
        except BaseException:
            if not resume and (fresh or set_aside_pending(logdir)):
                abandon_start(logdir)
            raise
        logger = Logger(logdir, purge_step=updates + 1 if resume else None)
        t = cfg.train

        def save() -> None:
            state = {"format": "dreamsac-1", "method": cfg.method, "config": cfg.to_dict(), "explore": "none",
                     "offline_data": str(data_dir.resolve()), "agent": model.state_dict(),
                     "optimizers": {k: o.state_dict() for k, o in model.optimizers().items()},
                     "counters": {"step": updates, "updates": updates, "episodes": 0, "credit": 0.0},
                     "rng": ckpt.rng_state(), "replay": {"rng": replay.rng.bit_generator.state, "total_added": 0}}
            why = ckpt.nonfinite_message(state)
            if why:
                print(f"dreamsac: not saving a checkpoint at update {updates}: {why}; the last good one is kept")
                return
            with ckpt.saving(logdir / "checkpoint.pt"):
                ckpt.save_rotating(logdir / "checkpoint.pt", state)
            started(logdir)  # a checkpoint of the new fit: an old run set aside by --overwrite goes

        stop: dict = {"signal": None}
        old = {s: signal.signal(s, lambda signum, _f: stop.__setitem__("signal", signum))
               for s in (signal.SIGTERM, signal.SIGINT)}
        row: dict = {}
        streak, start, last = 0, time.time(), updates
        scorer = ProgressScores(cfg) if t.curve_every else None
        if scorer is not None:
            _trim_curve(logdir / "curve.jsonl", updates if state is not None else -1)

        def score() -> None:
            nonlocal start
            began = time.time()
            scores = scorer(model, logdir / "curve")
            with open(logdir / "curve.jsonl", "a") as fh:
                fh.write(json.dumps({"updates": updates, **scores}) + "\n")
            start += time.time() - began  # perf/updates_per_s counts updates, not scoring

        try:
            if scorer is not None and state is None:
                score()
            while updates < total and stop["signal"] is None:
                batch = model.to_torch(replay.sample(cfg.replay.batch, cfg.replay.length), pin=True)
                post, metrics = model.world_model_step(batch)
                if fresh:  # the new fit runs: an old run set aside by --overwrite is deleted now
                    started(logdir)
                    fresh = False
                updates += 1
                logger.add({k: float(v) for k, v in metrics.items()})
                streak = streak + 1 if post is None else 0
                if t.max_nonfinite and streak >= t.max_nonfinite:
                    raise NonFiniteError(f"{streak} updates in a row had a non-finite loss (skipped); check {data_dir} "
                                         f"and the learning rates, then resume")
                if updates % t.log_every == 0 or updates == total:
                    dt = max(time.time() - start, 1e-9)
                    row = logger.write(updates, {"perf/updates_per_s": (updates - last) / dt})
                    start, last = time.time(), updates
                if scorer is not None and (updates % t.curve_every == 0 or updates == total):
                    score()
                if t.save_every and updates % t.save_every == 0:
                    save()
        except BaseException:
            logger.close()
            raise
        finally:
            for s, handler in old.items():
                signal.signal(s, handler)
            if scorer is not None:
                scorer.close()
        save()
        logger.close()
        return {**row, "updates": updates, "interrupted": stop["signal"]}


def _start_fit(cfg: Config, data_dir: Path, logdir: Path, state: dict | None, obs: dict,
               action_dim: int) -> tuple[WorldModelLearner, Replay, int]:
    """The start of a fit in its (locked, opened) run directory: config.yaml, offline.json, the
    world model (with a fit --from's source loaded), the dataset's replay, and a checkpoint's
    state. Returns (model, replay, updates done)."""
    save_config(cfg, logdir / "config.yaml")
    ckpt.atomic_write_text(logdir / "offline.json", json.dumps({"data": str(data_dir.resolve())}) + "\n")
    if cfg.threads:
        torch.set_num_threads(cfg.threads)
    torch.manual_seed(cfg.seed)
    model = WorldModelLearner(obs, action_dim, cfg, resolve_device(cfg.device))
    if cfg.adapt.mode != "none":  # fit --from: load the source world model, freeze per mode
        prepare(model, cfg, logdir, load_source=state is None)
    replay = Replay.from_folder(data_dir, cfg.replay.capacity, cfg.seed, obs["image"], action_dim)
    steps = len(replay)
    if steps < cfg.replay.length:
        raise ReplayError(f"{data_dir} holds {steps} steps, fewer than one chunk of replay.length={cfg.replay.length}")
    updates = 0
    if state is not None:
        # the world model's keys: a fit before WorldModelLearner saved a whole agent
        model.load_state_dict({k: v for k, v in state["agent"].items() if k.startswith("wm.")})
        load_optimizer_state(model.wm_opt, state["optimizers"]["wm_opt"])
        updates = state["counters"]["updates"]
        ckpt.set_rng_state(state["rng"])
        replay.rng.bit_generator.state = state["replay"]["rng"]
    return model, replay, updates


def _trim_curve(path: Path, updates: int) -> None:
    """Keep the curve rows up to `updates` (a resumed fit recomputes those after its checkpoint);
    a torn last line from a crash is dropped."""
    if not path.exists():
        return
    rows = []
    for line in path.read_text().splitlines():
        try:
            row = json.loads(line)
        except json.JSONDecodeError:
            continue
        if isinstance(row, dict) and row.get("updates", 0) <= updates:
            rows.append(line)
    ckpt.atomic_write_text(path, "".join(r + "\n" for r in rows))


class ProgressScores:
    """Scores of a world model on fixed fresh episodes of cfg's env, for learning curves.

    The episodes (random actions, seed `seed`) are collected once; each call returns, at
    horizons 16 and 50 of the open-loop prediction from C = 5 context frames (probes) or one
    frame: `foreground_mse_h*`, on the probes `position_error_h*` and `state_rmse_h*` (the
    latent read-out of `dreamsac evaluate`, refitted on the first half of the episodes at
    every call), and the "copy" reference of each.
    """

    def __init__(self, cfg: Config, episodes: int = 4, windows: int = 8, seed: int = 12345,
                 horizons: tuple[int, ...] = (16, 50)):
        self.horizons, self.windows, self.seed = horizons, windows, seed
        self.env = make_env(cfg.env.name, seed=seed, **env_kwargs(cfg))
        self.probe = cfg.env.name.startswith("probe:")
        self.opts = E.EvalOptions(episodes=episodes, max_steps=max(horizons) + 60, seed=seed)
        self.episodes = None
        self.context = 5 if self.probe else 1

    @torch.no_grad()
    def __call__(self, model, out: Path) -> dict:
        """Score `model`'s world model (`model.wm`: a `WorldModelLearner` or an agent)."""
        if self.episodes is None:  # random actions: the model does not act
            self.episodes = E.collect(self.env, model, self.opts)
        out.mkdir(parents=True, exist_ok=True)
        was_training = model.wm.training
        model.wm.eval()
        try:
            win = windows(self.episodes, max(self.horizons), self.windows, np.random.default_rng(self.seed),
                          self.context)
            frames = np.concatenate([ep["image"] for ep in self.episodes])
            pred = E.evaluate_prediction(model.wm, win, self.horizons, out, 1, frames, self.env if self.probe else None,
                                         use_context=self.context > 1)
            row = {}
            for h in map(str, self.horizons):
                for key in ("foreground_mse", "position_error"):
                    if key in pred:
                        row[f"{key}_h{h}"] = pred[key][h]
                        row[f"copy/{key}_h{h}"] = pred["references"]["copy"][key][h]
            if self.probe:
                ro = E.evaluate_readout(model.wm, self.env, self.episodes, self.horizons, self.windows, self.seed)
                for h in map(str, self.horizons):
                    row[f"state_rmse_h{h}"] = ro["model"][h]
                    row[f"copy/state_rmse_h{h}"] = ro["copy"][h]
        finally:
            model.wm.train(was_training)
        return row

    def close(self) -> None:
        self.env.close()


POLICIES = ("random", "zero")  # collect's built-in policies; anything else is a run directory
DATASET_META = "dataset.json"
PARTIAL_MARK = ".dreamsac-collect"  # marks OUT.partial/ as collect's own temporary folder


def _claim_partial(partial: Path) -> RunLock:
    """Make `partial` collect's temporary folder, locked (a second collect of the same --out
    gets RunInUse). A leftover one of collect's (it has PARTIAL_MARK) is emptied; a folder or
    link of that name that collect did not make is refused with one line, never touched."""
    if partial.is_symlink() or (partial.exists() and not (partial / PARTIAL_MARK).is_file()):
        raise RunError(f"{partial} exists and was not made by `dreamsac collect` (it has no {PARTIAL_MARK} "
                       f"marker); collect writes its episodes there before renaming: move or rename it, or "
                       f"choose another --out")
    fresh = not partial.exists()
    partial.mkdir(parents=True, exist_ok=True)
    if fresh:
        (partial / PARTIAL_MARK).write_text("a temporary folder of `dreamsac collect`\n")
    lock = RunLock(partial)
    for f in partial.iterdir():  # a leftover of an interrupted collect: started afresh
        if f.name not in (PARTIAL_MARK, ".lock"):
            shutil.rmtree(f) if f.is_dir() and not f.is_symlink() else f.unlink()
    return lock


def collect(env_name: str, out: str | Path, episodes: int, seed: int = 0, steps: int | None = None,
            policy: str | Path = "random", env_kwargs: dict | None = None) -> dict:
    """Write `episodes` episodes of `env_name` into `out` (replay format, one file each).

    policy "random": uniform actions from np.random.default_rng(seed); "zero": a = 0 at every
    step (the autonomous system: a probe's energy is conserved); or a run directory, whose
    behaviour policy acts (sampling, as during collection). Probes also store the true (q, p)
    as `state`. `out/dataset.json` records the env, policy, seed, counts and env keywords (and a
    probe's `settings()`). Returns counts.
    """
    out = Path(out)
    if out.exists() and any(out.iterdir()):
        what = "episodes" if any(out.glob("*.npz")) else "files"
        raise RunError(f"{out} already holds {what}; choose another --out (datasets are never mixed)")
    agent = None
    if isinstance(policy, str) and policy not in POLICIES:
        policy = Path(policy)
    if isinstance(policy, Path):
        _, agent, _ = load_run(policy)
    # written into a sibling folder and renamed when complete: a crash or signal never leaves
    # a partial dataset under `out`; a leftover .partial folder is reused only if it carries
    # collect's own marker (a user's folder of that name is refused, never deleted)
    partial = out.with_name(out.name + ".partial")
    if out.is_symlink():
        raise RunError(f"--out {out} is a symbolic link; give the dataset's own folder (a new name)")
    lock = _claim_partial(partial)
    try:
        return _collect_into(partial, out, env_name, episodes, seed, steps, policy, agent, env_kwargs)
    finally:
        lock.release()


def _collect_into(partial: Path, out: Path, env_name: str, episodes: int, seed: int, steps: int | None,
                  policy: str | Path, agent, env_kwargs: dict | None) -> dict:
    """collect's episodes into its claimed (locked) `partial` folder, renamed to `out` when
    complete; collect's own marker and lock file leave only after the rename, so a second
    collect of the same --out meets either the lock or a finished dataset."""
    env = make_env(env_name, seed=seed, **(env_kwargs or {}))
    rng = np.random.default_rng(seed)
    shape = (1, *env.action_space.shape)
    total = 0
    try:
        replay = Replay(partial, capacity=10**9, seed=seed)
        driver = Driver(single(env), info_keys=("state",))
        for e in range(episodes):
            if agent is not None:
                act = AgentPolicy(agent, 1)
            elif policy == "zero":
                act = zero(shape)
            else:
                act = uniform(rng, shape)
            episode, _ = driver.episode(act, seed=seed + e, max_steps=steps)
            for step in episode:
                if "state" in step:
                    step["state"] = step["state"].astype(np.float32)
                replay.add(step)
            total += len(episode)
        settings = getattr(env.unwrapped, "settings", None)
        name = policy if isinstance(policy, str) else str(Path(policy).resolve())
        meta = {"env": env_name, "policy": name, "seed": seed, "episodes": episodes, "steps": total,
                "max_steps": steps, "env_kwargs": {k: (v if isinstance(v, (bool, int, float, str)) or v is None
                                                       else str(v)) for k, v in (env_kwargs or {}).items()},
                **({"env_settings": settings()} if callable(settings) else {})}
        ckpt.atomic_write_text(partial / DATASET_META, json.dumps(meta, indent=1) + "\n")
    finally:
        env.close()
    if out.exists():  # an empty folder (checked above): replaced by the complete dataset
        out.rmdir()
    partial.rename(out)
    for own in (PARTIAL_MARK, ".lock"):  # collect's own files, not the dataset's
        (out / own).unlink(missing_ok=True)
    return {"episodes": episodes, "steps": total, "out": str(out), "policy": name}
