"""`dreamsac` command line: train, pretrain, finetune, evaluate, report, sweep, config, envs.

    dreamsac train --env dmc:walker_walk --method dreamerv3 --logdir runs/x --preset tiny \\
                   --set train.steps=2000 replay.batch=8
    dreamsac train --logdir runs/x --resume          # continue where it stopped
    dreamsac pretrain --env dmc:walker_walk --method dreamsac --explore symmetry --logdir runs/p
    dreamsac finetune --from runs/p --env dmc:walker_walk --mode finetune --logdir runs/f
    dreamsac finetune --from runs/p --env dmc:walker_walk --variant gravity --mode finetune --logdir runs/g
    dreamsac evaluate runs/p runs/f                  # world-model evaluations into RUN/eval/
    dreamsac evaluate runs/p --set dreamsac.imag_integrator=euler   # ... into RUN/eval_<overrides>/
    dreamsac report runs/ --out report               # paper-style tables, curves, one HTML page
    dreamsac collect --env probe:pendulum --out data/pend --episodes 60   # a fixed dataset
    dreamsac fit --data data/pend --env probe:pendulum --method dreamsac --logdir runs/fp --preset probe
    dreamsac sweep probe --local --report            # the offline probe study (docs/results/probe/)
    dreamsac sweep small --local                     # a grid of jobs (Ray without --local)
    dreamsac config --preset 12m paper               # print the resolved config
    dreamsac envs                                    # list environment names
"""

from __future__ import annotations

import argparse
import errno
import json
import math
import re
import sys
import traceback
import zipfile
from pathlib import Path

import yaml

from dreamsac.adaptation import FINETUNE_MODES, MODES
from dreamsac.agent import resolve_device
from dreamsac.config import (RESUME_KEYS, SEED_MAX, SEED_TEXT, Config, adaptation_config, known_presets, load_config,
                             resume_config)
from dreamsac.envs import env_kwargs, known_envs, make_env
from dreamsac.envs.registry import parse_env_name
from dreamsac.envs.variants import SPLITS, get_variant
from dreamsac.errors import ConfigError, DreamsacError, Interrupted
from dreamsac.evaluation.evaluate import EvalOptions, evaluate_run
from dreamsac.evaluation.probe_report import build_probe_report
from dreamsac.evaluation.report import build_report
from dreamsac.explore import EXPLORATIONS
from dreamsac.offline import collect, dataset_policy, fit
from dreamsac.rundir import RunLock, recover, set_aside_pending
from dreamsac.sweep import run_sweep, shipped_grids
from dreamsac.train import Trainer


class UsageError(SystemExit):
    """Command-line options that cannot work (a count below 1, options that contradict each
    other): `main` prints the message as one line on stderr and the process exits 2, like
    argparse's own errors (a SystemExit, as theirs is). Checked before anything is written."""

    def __init__(self, message: str):
        super().__init__(message)
        self.code = 2


def _config_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--preset", nargs="*", default=[], metavar="NAME",
                   help=f"presets from configs.yaml merged in order (known: {', '.join(known_presets())})")
    p.add_argument("--set", nargs="*", default=[], metavar="KEY=VALUE", dest="overrides",
                   help="dotted overrides applied last, e.g. train.steps=1e6 model.size=12m")
    p.add_argument("--env", help="environment name, e.g. dmc:walker_walk or fetch:reach (= --set env.name=...)")
    p.add_argument("--method", help="dreamerv3 | dreamsac | hgn (= --set method=...; hgn: the HGN++-style "
                                    "reference, method dreamsac with the hgn preset last, for `fit` and "
                                    "`evaluate`)")
    p.add_argument("--seed", type=int, help=f"random seed, 0 to {SEED_MAX} (= --set seed=...)")
    p.add_argument("--device", help="auto | cpu | cuda | cuda:N | mps; a run checks that this machine has it "
                                    "(= --set device=...)")
    p.add_argument("--variant", help="OOD variant of --env (docs/envs.md): view, goal, objects, gravity, "
                                     "friction, heavy, dist (= --set env.variant=...)")
    p.add_argument("--split", choices=("train", "test"),
                   help="side of --variant (= --set env.split=...); default train, finetune and fit --from: test")


def _run_args(p: argparse.ArgumentParser, logdir_help: str, resume_help: str) -> None:
    p.add_argument("--logdir", required=True, type=Path, help=logdir_help)
    p.add_argument("--resume", action="store_true", help=resume_help)
    p.add_argument("--overwrite", action="store_true",
                   help="replace the run already in LOGDIR (its checkpoints, logs and replay are deleted)")


def _explore(args) -> str | None:
    if args.command != "pretrain":
        return None
    return args.explore or "symmetry"


def _variant(args) -> list[str]:
    if args.variant is None:
        if args.split is not None:
            raise UsageError("dreamsac: --split needs --variant")
        return []
    split = args.split or ("test" if args.command == "finetune" or getattr(args, "source", None) else "train")
    return [f"env.variant={args.variant}", f"env.split={split}"]


def _resolve(args) -> Config:
    if args.command in ("train", "pretrain") and (args.method == "hgn" or "method=hgn" in args.overrides):
        raise UsageError(f"dreamsac {args.command}: --method hgn is a world-model reference that does not act "
                         "(its filter is not trained); fit it with `dreamsac fit --method hgn --data DIR` and "
                         "score it with `dreamsac evaluate` (docs/research.md)")
    extra = [f"{k}={v}" for k, v in (("env.name", args.env), ("method", args.method),
                                      ("seed", args.seed), ("device", args.device),
                                      ("explore.kind", _explore(args))) if v is not None]
    extra += _variant(args)
    return load_config(args.preset, [*extra, *args.overrides])


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="dreamsac", description="DreamSAC and DreamerV3 from pixels.")
    parser.add_argument("--debug", action="store_true", help="show the full traceback of an error")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    p = sub.add_parser("train", help="train an agent on one environment (from pixels)",
                       description="Train an agent with the task reward. Writes LOGDIR/config.yaml, "
                                   "checkpoint.pt, metrics.jsonl, tb/, replay/ and predictions/.")
    _run_args(p, "run directory (created if missing)",
              "continue the run in LOGDIR from its checkpoint, config.yaml and replay; --set may change "
              "only the settings that cannot corrupt the saved state (train.*, replay.batch, "
              "replay.length, threads, ...; docs/config.md)")
    _config_args(p)

    p = sub.add_parser("pretrain", help="unsupervised pretraining with an intrinsic reward",
                       description="Pretrain world model and an intrinsic actor-critic without the "
                                   "task reward (it is only logged). The checkpoint in LOGDIR is what "
                                   "adaptation loads. Same run directory and resume as `train`.")
    _run_args(p, "run directory (created if missing)", "continue the run in LOGDIR (see train --resume)")
    p.add_argument("--explore", choices=EXPLORATIONS, default=None,
                   help="intrinsic reward: symmetry (RND annealed into |dH|, needs --method dreamsac), "
                        "rnd, icm, plan2explore, or a random policy (default: symmetry)")
    _config_args(p)

    p = sub.add_parser("finetune", help="adapt a pretrained checkpoint to a task (zero-shot, finetune, "
                                        "finetune-h or finetune-wm)",
                       description="Adapt a pretrained world model to the task reward of --env: "
                                   "zero-shot freezes the world model; finetune (the paper's loop) "
                                   "fine-tunes only H and g, at adapt.hamiltonian_lr; finetune-h also "
                                   "the continue head; finetune-wm every world-model part but the "
                                   "encoder (GRU, decoder, prior variance at the world-model LR). The "
                                   "reward head, actor and critic are new. "
                                   "The architecture comes from the checkpoint; presets and --set apply "
                                   "on top (train.*, adapt.*, behavior.* are the ones to change). "
                                   "Writes LOGDIR like `train`, plus adaptation.json.")
    p.add_argument("--from", dest="source", type=Path, metavar="RUN_OR_CHECKPOINT",
                   help="the pretrained run directory or its checkpoint.pt (required unless --resume)")
    p.add_argument("--mode", choices=MODES, help="zero-shot (Option A), finetune (Option B: only H and g "
                                                "adapt), finetune-h (and the continue head) or finetune-wm "
                                                "(all but the encoder) (required unless --resume)")
    _run_args(p, "run directory of the adaptation (new)", "continue the adaptation run in LOGDIR")
    _config_args(p)

    p = sub.add_parser("fit", help="train a world model alone on a fixed dataset (no env, no actor-critic)",
                       description="Offline world-model training (docs/evaluation.md): every method sees the "
                                   "same episodes of DATA and an update costs the world model alone "
                                   "(no actor-critic is built). --set train.updates=N sets the number of "
                                   "world-model updates (0, the default: train.steps, as fits counted "
                                   "before). LOGDIR is an ordinary run directory that `dreamsac evaluate` "
                                   "scores.")
    p.add_argument("--data", type=Path, help="folder of episodes (from `dreamsac collect`; required)")
    p.add_argument("--from", dest="source", help="adapt this run's world model offline (needs --mode)")
    p.add_argument("--mode", choices=FINETUNE_MODES,
                   help="with --from: what is fine-tuned, as in `dreamsac finetune` (docs/adaptation.md)")
    _run_args(p, "run directory (created if missing)", "continue the fit in LOGDIR (same --data)")
    _config_args(p)

    p = sub.add_parser("collect", help="write a fixed dataset of episodes (random, zero or a run's policy)",
                       description="Act in --env for --episodes episodes from --seed and write them to --out "
                                   "in the replay format (probes keep the true state), with OUT/dataset.json "
                                   "recording the env, its options, the policy and the seed. Never mixes "
                                   "datasets. Probe options go in the name (docs/envs.md), e.g. --env "
                                   "'probe:spring?radius=0.8,bg=grey' or 'probe:pendulum?params=dm' --size 32 "
                                   "(the DM suite's setting); fit on the data with the same --env and "
                                   "--set env.size=SIZE.")
    p.add_argument("--env", required=True, help="environment name, e.g. probe:pendulum, or a probe with options: "
                                                "probe:NAME?radius=R,bg=dark|grey|LEVEL,params=default|dm")
    p.add_argument("--out", required=True, type=Path, help="new folder for the episodes")
    p.add_argument("--episodes", type=int, default=20, help="episodes, >= 1 (default 20)")
    p.add_argument("--steps", type=int, help="agent steps per episode at most, >= 1 (default: the env's limit)")
    p.add_argument("--seed", type=int, default=0, help=f"seed of the env resets and random actions, 0 to {SEED_MAX} "
                                                       "(default 0)")
    p.add_argument("--size", type=int, default=64, help="image side, a power of two >= 16 (default 64; 32 for "
                                                        "the HGN / DM suite comparison)")
    p.add_argument("--variant", help="OOD variant (docs/envs.md), e.g. gravity")
    p.add_argument("--split", choices=("train", "test"),
                   help="side of --variant (default test: the changed physics)")
    p.add_argument("--policy", default="random",
                   help="random (default: uniform actions), zero (a = 0 every step: the autonomous system, "
                        "energy conserved on the probes, like HGN's data) or a run directory whose behaviour "
                        "acts (a directory named zero or random: ./zero)")

    p = sub.add_parser("config", help="print the resolved configuration as YAML",
                       description="Resolve presets and overrides, check them (settings, env name and "
                                   "variant, as a run does; the device's form, not whether this machine "
                                   "has it) and print the result.")
    _config_args(p)

    p = sub.add_parser("evaluate", help="world-model evaluations of a run, into RUN/eval/",
                       description="Open-loop prediction MSE at the paper's horizons, energy drift Euler "
                                   "vs leapfrog, H over time, view invariance with t-SNE, and on the "
                                   "probes the learned-vs-true energy correlation. Writes "
                                   "RUN/eval/metrics.json and PNGs (docs/evaluation.md).")
    p.add_argument("runs", nargs="+", type=Path, metavar="RUN", help="run directories")
    p.add_argument("--episodes", type=int, default=4, help="fresh episodes to collect (default 4)")
    p.add_argument("--max-steps", type=int, default=250, help="agent steps per episode at most (default 250)")
    p.add_argument("--policy", choices=("auto", "random", "zero", "agent"), default="auto",
                   help="who acts in the fresh episodes: a uniform-random policy (random: the same "
                        "data for every run of a task), a = 0 (zero: the autonomous system) or the "
                        "run's behaviour policy; default auto: zero for a `dreamsac fit` on "
                        "`collect --policy zero` data (the system it was trained on), random otherwise")
    p.add_argument("--horizons", type=int, nargs="+", help="prediction horizons (default: the paper's "
                                                           "for the env: DMC 16 100, Fetch 8 16)")
    p.add_argument("--windows", type=int, default=16, help="prediction start frames (default 16)")
    p.add_argument("--drift-steps", type=int, default=100, help="zero-action rollout for sigma_H (default 100)")
    p.add_argument("--view-states", type=int, default=8, help="states rendered from every view (default 8)")
    p.add_argument("--context", type=int, default=0,
                   help="also score predictions conditioned on C real frames (prediction_context); "
                        "default: 5 on the probes, none elsewhere (the paper conditions on 1)")
    p.add_argument("--no-tsne", action="store_true", help="skip the t-SNE plot")
    p.add_argument("--seed", type=int, default=12345, help=f"seed of the episodes and samples, 0 to {SEED_MAX} "
                                                           "(default 12345)")
    p.add_argument("--set", nargs="*", default=[], metavar="KEY=VALUE", dest="overrides",
                   help="step the trained model differently: only dreamsac.imag_integrator (the open "
                        "loop's), dreamsac.train_integrator (the filter's) and dreamsac.dt; writes "
                        "RUN/eval_<overrides> and leaves RUN/eval as it was")
    p.add_argument("--name", default="", help="write RUN/eval_NAME instead of RUN/eval (default with --set: "
                                              "from the overrides)")
    p.add_argument("--vpt-steps", type=int, default=300, help="predicted steps of the VPT windows, the cap of "
                                                              "VPT, on long episodes of their own (default 300)")
    p.add_argument("--vpt-sequences", type=int, default=16, help="long episodes (one VPT window each; default 16)")
    p.add_argument("--vpt-threshold", type=float, default=0.025, help="e_t above which a frame is not valid "
                                                                      "(default 0.025, Botev et al.)")
    p.add_argument("--h-drift-steps", type=int, default=200, help="zero-action open loop of the relative H "
                                                                  "drift (default 200)")
    p.add_argument("--poly-degree", type=int, default=3, help="degree of the polynomial read-out, 1-5 (default 3)")

    p = sub.add_parser("report", help="the paper's tables and figures from evaluated runs",
                       description="Collect runs (any folder with checkpoint.pt under each RUN_DIR), "
                                   "their RUN/eval/metrics.json and metrics.jsonl, and write Markdown "
                                   "tables shaped like the paper's Tables 1-4 and 8 (mean ± std over "
                                   "seeds, best in bold), learning curves with seed bands, and one "
                                   "self-contained HTML page.")
    p.add_argument("roots", nargs="+", type=Path, metavar="RUN_DIR", help="run directories or folders of runs")
    p.add_argument("--out", type=Path, default=Path("report"), help="output folder (default ./report)")
    p.add_argument("--title", default="DreamSAC report", help="page title")
    p.add_argument("--probe", action="store_true",
                   help="the physics-probe study's report (offline fits and adaptations; docs/results/probe/)")

    p = sub.add_parser("sweep", help="run a grid of pretrain/finetune/evaluate jobs (Ray or one by one)",
                       description="Expand GRID (a YAML file, or the name of a shipped grid: "
                                   f"{', '.join(shipped_grids())}) into jobs and run them: on Ray "
                                   "(this machine by default, a cluster with --address) or one after "
                                   "another with --local. Done jobs are skipped on rerun; a failed job "
                                   "is reported with its log and does not stop the others.")
    p.add_argument("grid", metavar="GRID", help="grid YAML file or shipped grid name")
    p.add_argument("--root", type=Path, help="output root (default: the grid's `root`)")
    p.add_argument("--local", action="store_true", help="run jobs one after another here, without Ray")
    p.add_argument("--address", help="Ray cluster address (e.g. ray://head:10001 or auto); default: "
                                     "start Ray on this machine")
    p.add_argument("--dry-run", action="store_true", help="list the jobs that would run, run nothing")
    p.add_argument("--report", action="store_true", help="write ROOT/report/ when the sweep finishes")

    sub.add_parser("envs", help="list the environment names make_env knows",
                   description="List every name accepted by --env.")
    return parser


def _run_config(args) -> Config:
    """The configuration of a train / pretrain / finetune / fit command (config.py has the
    three routes): the saved one, plus the safe --set keys, on --resume; else presets and
    overrides, on the source run's configuration for an adaptation."""
    if args.resume and args.overwrite:
        raise UsageError("dreamsac: --resume and --overwrite contradict each other; give one")
    if args.resume:
        if (args.preset or args.env or args.method or args.seed is not None or getattr(args, "explore", None)
                or args.variant or args.split):
            raise UsageError("dreamsac: with --resume the run keeps its saved config.yaml; only --set "
                             f"{', '.join(RESUME_KEYS)} may change")
        _check_not_in_use(args.logdir)
        return resume_config(args.logdir, args.overrides)
    if args.command == "finetune" or (args.command == "fit" and (args.source or args.mode)):
        if args.source is None or args.mode is None:
            raise UsageError(f"dreamsac {args.command}: --from and --mode are required for a new adaptation run")
        _check_source_is_not_logdir(args)
        extra = [f"{k}={v}" for k, v in (("env.name", args.env), ("seed", args.seed), ("device", args.device))
                 if v is not None]
        return adaptation_config(args.source, args.mode, args.preset, [*extra, *_variant(args), *args.overrides],
                                 method=args.method)
    return _resolve(args)


def _check_not_in_use(logdir: Path) -> None:
    """--resume: a run directory another process runs in (it holds DIR/.lock) is refused as in
    use (RunInUse, one line), also before that run's first checkpoint, when resume_config would
    say there is nothing to resume; an --overwrite that a kill interrupted is undone first
    (`rundir.recover`), so the run to resume is in place. Creates nothing where there is no
    lock file."""
    if (logdir / ".lock").is_file() or set_aside_pending(logdir):
        with RunLock(logdir):
            recover(logdir)  # an --overwrite that a kill interrupted: the old run comes back first


def _check_source_is_not_logdir(args) -> None:
    """finetune / fit --from SRC --logdir DIR: SRC must not be DIR or a checkpoint in it (after
    resolving links and `..`): the new run would replace (with --overwrite: first delete) the
    checkpoint and config.yaml it starts from."""
    src, dst = Path(args.source).resolve(), Path(args.logdir).resolve()
    if src == dst or (src.parent == dst and not src.is_dir()):
        raise UsageError(f"dreamsac {args.command}: --from {args.source} is in --logdir {args.logdir}: the new run "
                         f"would replace the checkpoint and config.yaml it starts from; give another --logdir")


def _check_env(cfg: Config) -> None:
    """env.name (and a probe's options), env.variant and env.split, refused in one line as a run
    refuses them when it builds its env (make_env), but before any run directory is touched.
    Only a probe is built (numpy alone, milliseconds: its option values are checked there)."""
    base, _ = parse_env_name(cfg.env.name)
    if cfg.env.variant:
        get_variant(base, cfg.env.variant, cfg.env.split)
    elif cfg.env.split not in SPLITS:
        raise ConfigError(f"'env.split' must be one of {', '.join(SPLITS)}, got {cfg.env.split!r}; "
                          f"set it with --split or --set env.split=...")
    if base.startswith("probe:"):
        make_env(cfg.env.name, **env_kwargs(cfg)).close()


def _check_runnable(cfg: Config) -> None:
    """What a run needs of this machine and its settings, checked before the Trainer (or fit)
    touches the run directory: the env as `_check_env`, and a device this machine has."""
    _check_env(cfg)
    resolve_device(cfg.device)


def _check_options(args, rules) -> None:
    """rules: (dest, lowest, what it counts); every value of the option (each one of an nargs
    list) must be >= lowest. One UsageError line naming the option otherwise."""
    for dest, low, what in rules:
        value = getattr(args, dest)
        for v in value if isinstance(value, list) else [value]:
            if v is not None and v < low:
                raise UsageError(f"dreamsac {args.command}: --{dest.replace('_', '-')} must be >= {low} ({what}), "
                                 f"got {v}")


def _check_seed_option(args) -> None:
    if not 0 <= args.seed <= SEED_MAX:
        raise UsageError(f"dreamsac {args.command}: --seed must be {SEED_TEXT}, got {args.seed}")


def _interrupted(args, step: int, signum: int) -> int:
    print(f"dreamsac: interrupted at step {step} (signal {signum}); checkpoint saved; "
          f"resume with: dreamsac {args.command} --logdir {args.logdir} --resume", file=sys.stderr)
    return 128 + int(signum)


def cmd_train(args) -> int:
    cfg = _run_config(args)
    _check_runnable(cfg)
    trainer = Trainer(cfg, args.logdir, resume=args.resume, overwrite=args.overwrite)
    summary = trainer.run()
    if trainer.interrupted is not None:
        return _interrupted(args, trainer.step, trainer.interrupted)
    keys = [k for k in ("episode/return", "eval/return_mean", "eval/success_rate", "wm/loss") if k in summary]
    print(f"done: step {trainer.step}, updates {trainer.updates}; "
          + ", ".join(f"{k} {summary[k]:.3f}" for k in keys) + f"; run directory {args.logdir}")
    return 0


def _recorded_data(record: Path) -> Path:
    """The dataset folder a fit recorded in LOGDIR/offline.json (one line if it is unreadable)."""
    try:
        data = json.loads(record.read_text())["data"]
        if not isinstance(data, str) or not data:
            raise TypeError
    except (ValueError, KeyError, TypeError):
        raise UsageError(f"dreamsac fit: {record} is not the fit's record (a JSON object with \"data\": the "
                         f"dataset folder); give the dataset again with --data DIR") from None
    return Path(data)


def _fitted_policy(run: Path) -> str:
    """`evaluate --policy auto`: zero where RUN is a fit on zero-action data (RUN/offline.json
    names the dataset, whose dataset.json records the policy), random otherwise."""
    record = run / "offline.json"
    try:
        data = _recorded_data(record) if record.is_file() else None
    except (OSError, UsageError):
        return "random"
    if data is not None and dataset_policy(data) == "zero":
        print(f"dreamsac evaluate: {run} was fitted on zero-action data ({data}); scoring it on zero-action "
              f"episodes (--policy random to score it on random actions)")
        return "zero"
    return "random"


def cmd_fit(args) -> int:
    cfg = _run_config(args)
    _check_runnable(cfg)
    data = args.data
    record = args.logdir / "offline.json"
    if data is None and args.resume and record.exists():
        data = _recorded_data(record)
    if data is None:
        raise UsageError("dreamsac fit: --data DIR is required (a folder written by `dreamsac collect`)")
    res = fit(cfg, data, args.logdir, resume=args.resume, overwrite=args.overwrite)
    if res["interrupted"] is not None:
        return _interrupted(args, res["updates"], res["interrupted"])
    print(f"done: {res['updates']} world-model updates; wm/loss {res.get('wm/loss', float('nan')):.3f}; "
          f"run directory {args.logdir}")
    return 0


def cmd_collect(args) -> int:
    kwargs = {"size": args.size, "shadows": False}
    if args.split and not args.variant:
        raise UsageError("dreamsac collect: --split needs --variant")
    _check_options(args, (("episodes", 1, "episodes to write"), ("steps", 1, "agent steps per episode at most")))
    if args.size < 16 or args.size & (args.size - 1):
        raise UsageError(f"dreamsac collect: --size must be a power of two >= 16 (what env.size accepts), "
                         f"got {args.size}")
    _check_seed_option(args)
    if args.variant:
        kwargs.update(variant=args.variant, split=args.split or "test")
    res = collect(args.env, args.out, args.episodes, args.seed, args.steps,
                  args.policy if args.policy in ("random", "zero") else Path(args.policy), kwargs)
    print(f"collected {res['episodes']} episodes, {res['steps']} steps ({res['policy']} policy) -> {res['out']}")
    return 0


EVALUATE_COUNTS = (("episodes", 1, "fresh episodes to collect"), ("max_steps", 1, "agent steps per episode"),
                   ("horizons", 1, "steps predicted ahead"), ("windows", 1, "prediction start frames"),
                   ("drift_steps", 1, "steps of the zero-action rollout"),
                   ("view_states", 1, "states rendered from every view"),
                   ("context", 0, "real frames to condition on; 0: the default"),
                   ("vpt_steps", 1, "predicted steps of the VPT windows"),
                   ("vpt_sequences", 1, "long episodes for VPT"),
                   ("h_drift_steps", 1, "steps of the H-drift open loop"))


def cmd_evaluate(args) -> int:
    _check_options(args, EVALUATE_COUNTS)
    if not 1 <= args.poly_degree <= 5:
        raise UsageError(f"dreamsac evaluate: --poly-degree must be 1 to 5 (the polynomial read-out's orders), "
                         f"got {args.poly_degree}")
    if not (math.isfinite(args.vpt_threshold) and args.vpt_threshold > 0):
        raise UsageError(f"dreamsac evaluate: --vpt-threshold must be a finite number > 0 (a frame error e_t), "
                         f"got {args.vpt_threshold}")
    _check_seed_option(args)
    for run in args.runs:
        if not (run / "checkpoint.pt").exists():
            raise FileNotFoundError(f"{run} is not a run directory (no checkpoint.pt)")
    for run in args.runs:
        policy = _fitted_policy(run) if args.policy == "auto" else args.policy
        opts = EvalOptions(episodes=args.episodes, max_steps=args.max_steps, policy=policy,
                           horizons=tuple(args.horizons or ()), windows=args.windows,
                           drift_steps=args.drift_steps, view_states=args.view_states, context=args.context,
                           tsne=not args.no_tsne, seed=args.seed, overrides=tuple(args.overrides),
                           name=args.name, vpt_steps=args.vpt_steps, vpt_sequences=args.vpt_sequences,
                           vpt_threshold=args.vpt_threshold, h_drift_steps=args.h_drift_steps,
                           poly_degree=args.poly_degree)
        res = evaluate_run(run, opts)
        pred = ", ".join(f"H={h} {v:.4f}" for h, v in res["prediction"]["horizons"].items())
        extra = ""
        if "energy" in res:
            t = res["energy"]["table8"]
            extra += f"; sigma_H euler {t['euler']['sigma_h']:.4g} leapfrog {t['leapfrog']['sigma_h']:.4g}"
        if "invariance" in res:
            extra += f"; view ratio {res['invariance']['ratio']:.3f}"
        if "probe" in res:
            extra += f"; corr(H, E) {res['probe']['pearson']:.3f}"
        print(f"{run}: MSE {pred}{extra} -> {opts.out_dir(run)}")
    return 0


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return _dispatch(args)
    except UsageError as err:  # one line, exit 2 (a SystemExit, it leaves main as argparse's do)
        print(err, file=sys.stderr)
        raise
    except Interrupted as err:  # a signal while a run started: the start was undone (rundir.starting)
        print(f"dreamsac: interrupted by signal {err.signum} while the run started; nothing of the new run was "
              f"kept (with --overwrite the old run is back)", file=sys.stderr)
        return 128 + err.signum
    except KeyboardInterrupt:  # e.g. a second Ctrl-C while a run shuts down (it skips the checkpoint)
        if args.debug:
            traceback.print_exc()
        print("dreamsac: interrupted", file=sys.stderr)
        return 130
    except Exception as err:
        message = _error_line(err)
        if message is None:  # not a bad input: a bug or a resource problem, shown in full
            raise
        if args.debug:
            traceback.print_exc()
        print(message + ("" if args.debug else " (--debug shows the traceback)"), file=sys.stderr)
        return 2


def _error_line(err: Exception) -> str | None:
    """One line for errors that bad input, files or settings cause; None for everything else."""
    if isinstance(err, ConfigError):
        return f"dreamsac: config error: {err}"
    if isinstance(err, OSError) and err.errno == errno.ENOSPC:  # DiskFull, or a raw ENOSPC
        return f"dreamsac: disk full: {err.strerror}"
    if isinstance(err, DreamsacError):  # the project's own: run directories, replay, checkpoints, settings
        return f"dreamsac: error: {err}"
    if _is_allocation_error(err):
        return (f"dreamsac: error: the model could not be allocated ({_allocation_size(err)}): its size settings "
                f"are too large for this machine; lower model.size or the widths (model.deter, model.hidden, "
                f"model.units, model.depth, model.layers, model.stoch, model.classes, the dreamsac.* widths), "
                f"or replay.batch / replay.length")
    if isinstance(err, yaml.YAMLError):
        mark = getattr(err, "problem_mark", None)
        where = f"{mark.name}, line {mark.line + 1}" if mark else "a YAML file"
        return f"dreamsac: error: {where} is not valid YAML ({getattr(err, 'problem', None) or err}); fix or restore it"
    if isinstance(err, zipfile.BadZipFile):
        return f"dreamsac: error: a file is not a valid zip/npz archive ({err}); restore or delete it"
    if isinstance(err, OSError):
        if not err.filename:
            return f"dreamsac: error: {err}"
        return f"dreamsac: error: cannot access {err.filename}: {err.strerror or err}; check the path and its permissions"
    return None


# What torch (CPU: DefaultCPUAllocator; CUDA / MPS: OutOfMemoryError) and NumPy say when an
# allocation fails or its size overflows; any other RuntimeError is a bug, shown in full.
_ALLOCATION_MESSAGES = ("can't allocate memory", "out of memory", "Cannot allocate memory",
                        "Storage size calculation overflowed")


def _is_allocation_error(err: Exception) -> bool:
    if isinstance(err, MemoryError):
        return True
    return isinstance(err, RuntimeError) and any(m in str(err) for m in _ALLOCATION_MESSAGES)


def _allocation_size(err: Exception) -> str:
    text = str(err)
    found = re.search(r"allocate (\d+) bytes", text)
    if found:  # the CPU allocator's count of bytes
        size, units = float(found.group(1)), ["bytes", "KiB", "MiB", "GiB", "TiB", "PiB", "EiB"]
        while size >= 1024 and len(units) > 1:
            size, units = size / 1024, units[1:]
        return f"tried to allocate {size:.4g} {units[0]}"
    found = re.search(r"[Tt]ried to allocate ([\d.]+ ?[KMGTPE]?i?B)", text)  # CUDA / MPS
    if found:
        return f"tried to allocate {found.group(1)}"
    return "out of memory" if isinstance(err, MemoryError) or "memory" in text else "its size overflows"


def _dispatch(args) -> int:
    if args.command in ("train", "pretrain", "finetune"):
        return cmd_train(args)
    if args.command == "fit":
        return cmd_fit(args)
    if args.command == "collect":
        return cmd_collect(args)
    if args.command == "config":
        cfg = _resolve(args)
        _check_env(cfg)
        print(yaml.safe_dump(cfg.to_dict(), sort_keys=False), end="")
        return 0
    if args.command == "evaluate":
        return cmd_evaluate(args)
    if args.command == "report":
        if args.probe:
            summary = build_probe_report(args.roots, args.out, args.title if args.title != "DreamSAC report"
                                         else "Physics probes: offline world models")
        else:
            summary = build_report(args.roots, args.out, args.title)
        print(f"report of {len(summary['runs'])} runs: {args.out / 'report.md'}, {args.out / 'report.html'}")
        return 0
    if args.command == "sweep":
        res = run_sweep(args.grid, args.root, local=args.local, address=args.address, dry_run=args.dry_run)
        if args.report and not args.dry_run and res["ran"] + res["skipped"] > 0:
            out = Path(res["root"]) / "report"
            (build_probe_report if res["offline"] else build_report)([Path(res["root"])], out, f"Sweep {args.grid}")
            print(f"report: {out / 'report.md'}")
        return 1 if res["failed"] or res["blocked"] else 0
    if args.command == "envs":
        print("\n".join(known_envs()))
        return 0
    return 1


if __name__ == "__main__":
    sys.exit(main())
