"""`dreamsac sweep GRID.yaml`: methods x tasks x variants x seeds x phases, on Ray or one by one.

A grid (dreamsac/grids/*.yaml; `dreamsac sweep small` finds a shipped one by name):

    name: small
    root: runs/sweep_small                 # where runs, logs and status files go (--root overrides)
    preset: [tiny]                         # presets of every job
    set: [threads=1]                       # overrides of every job
    tasks: [dmc:cartpole_swingup]
    variants: ["", gravity]                # "" = in distribution; or {task: [variants]}
    seeds: [0, 1]
    phases: [pretrain, finetune, train, evaluate]   # any subset
    methods:      # label -> method, explore (absent: trained on the task), set, mode, share
      DreamSAC: {method: dreamsac, explore: symmetry}
      DreamSAC 0-shot: {method: dreamsac, explore: symmetry, mode: zero-shot, share: DreamSAC}
      DreamerV3+Policy: {method: dreamerv3}
    pretrain: {set: [train.steps=2000]}
    finetune: {mode: finetune, set: [train.steps=1000]}
    train: {set: [train.steps=3000]}
    evaluate: {args: [--episodes, "2"]}
    cpus_per_job: 1

Expansion, per task, method and seed: a method with `explore` pretrains once (per variant whose
train split differs from the plain task: view, goal, objects, dist; `share: LABEL` reuses another
method's pretraining, e.g. for a 0-shot row), then adapts (`mode`, default the `finetune`
section's) to every variant's test split, and to the plain task for ""; a method without
`explore` is trained from scratch on each target (`train` phase: the DreamerV3+Policy oracle).
Variants not defined for a task are left out. `evaluate` runs on every pretrained and trained
run (Tables 1, 8); adapted runs are scored by their final evaluation (Tables 2-4).

An offline grid (phases collect / fit / evaluate / adapt, e.g. `dreamsac sweep probe`) instead
collects one fixed dataset per task and fits every method's world model on it for the same
number of updates; see `expand_offline` and dreamsac/grids/probe.yaml.

Each job's state is ROOT/_status/<job>.json (done / interrupted / failed) and its output
ROOT/_logs/<job>.log. A job whose run exits 130 / 143 (SIGINT / SIGTERM, checkpointed) is
interrupted, not done: it is left out of the report, its dependants wait, and a rerun
resumes it. A rerun skips done jobs, retries failed ones and resumes interrupted runs from their checkpoints;
a failed job is reported with its log and only the jobs that depend on it are skipped.

Signals (`--local`): each job runs in its own session (process group), so a terminal's Ctrl-C
reaches the sweep only, and the sweep forwards SIGTERM and SIGINT (SIGHUP as SIGTERM) to the
running job's group. The job stops as after a direct signal (a checkpoint, exit 143 / 130); the
sweep waits for it, records it `interrupted`, starts no further job, prints one line on stderr
(rerun the same command to resume: done jobs are skipped) and exits 128 + the signal (143 /
130 / 129; `SweepInterrupted`). A second signal is forwarded too, and the job takes it as a run
in a terminal does (it stops at once, perhaps before its final checkpoint; a rerun resumes from
the last one it has); a third kills the job's group (SIGKILL). The sweep never exits before its
job is gone, so no job is left running on its own; a signal the sweep was started ignoring
(nohup, `&` in a script) stays ignored. On Ray (no --local) signals are not forwarded.
"""

from __future__ import annotations

import contextlib
import json
import os
import select
import shlex
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import yaml

from dreamsac.adaptation import FINETUNE_MODES
from dreamsac.checkpoint import atomic_write_text
from dreamsac.config import SEED_MAX
from dreamsac.envs import variants_for
from dreamsac.errors import ConfigError
from dreamsac.rundir import holds_run

GRID_KEYS = {"name", "root", "preset", "set", "tasks", "variants", "seeds", "phases", "methods",
             "pretrain", "finetune", "train", "evaluate", "cpus_per_job", "collect", "fit", "adapt"}
PHASES = ("pretrain", "finetune", "train", "evaluate", "collect", "fit", "adapt")
ONLINE = PHASES[:4]  # a grid's phases when it names none
OFFLINE = {"collect", "fit", "adapt"}  # the offline world-model study (`dreamsac sweep probe`)
METHOD_KEYS = {"method", "explore", "set", "mode", "share", "stages", "preset"}
STAGE_KEYS = {"mode", "set"}
OWN_TRAIN_SPLIT = {"view", "goal", "objects", "dist"}   # variants whose train split is not the plain task
GRID_DIR = Path(__file__).parent / "grids"


@dataclass
class Job:
    id: str                      # also the path of its run directory under ROOT
    argv: list[str]              # arguments of `dreamsac`
    run: Path                    # run directory it writes (or evaluates)
    deps: list[str] = field(default_factory=list)
    meta: dict = field(default_factory=dict)
    resumable: bool = True       # train/pretrain/finetune resume from a checkpoint


def find_grid(name_or_path: str) -> Path:
    p = Path(name_or_path)
    if p.exists():
        return p
    shipped = GRID_DIR / f"{name_or_path}.yaml"
    if shipped.exists():
        return shipped
    raise FileNotFoundError(f"no grid file {name_or_path!r}; shipped grids: {', '.join(shipped_grids())}")


def shipped_grids() -> list[str]:
    """The names of the grids in dreamsac/grids/."""
    return sorted(f.stem for f in GRID_DIR.glob("*.yaml"))


def load_grid(path: Path) -> dict:
    """The grid in `path`, checked: its keys, the types of their values (`check_types`), its
    phases and the names its sections refer to. A bad grid raises ConfigError naming the file
    and the key (the CLI prints it as one line)."""
    grid = yaml.safe_load(Path(path).read_text()) or {}
    if not isinstance(grid, dict):
        raise ConfigError(f"grid {path}: expected a mapping of keys ({', '.join(sorted(GRID_KEYS))}), "
                          f"got {type(grid).__name__} {grid!r:.60}")
    unknown = set(grid) - GRID_KEYS
    if unknown:
        raise ConfigError(f"grid {path}: unknown grid keys {sorted(unknown)}; valid: {sorted(GRID_KEYS)}")
    check_types(grid, path)
    for key in ("tasks", "methods", "seeds"):
        if not grid.get(key):
            raise ConfigError(f"grid {path}: needs a non-empty '{key}'")
    bad = set(grid.get("phases", ONLINE)) - set(PHASES)
    if bad:
        raise ConfigError(f"grid {path}: unknown phases {sorted(bad)}; valid: {list(PHASES)}")
    phases = set(grid.get("phases", ONLINE))
    if phases & OFFLINE and phases & {"pretrain", "finetune", "train"}:
        raise ConfigError(f"grid {path}: a grid is either online (pretrain / finetune / train) or offline "
                          f"(collect / fit / adapt), not both; phases: {sorted(phases)}")
    stray = set((grid.get("adapt") or {}).get("tasks") or []) - set(grid["tasks"])
    if stray:
        raise ConfigError(f"grid {path}: adapt.tasks names {sorted(stray)}, not among the grid's tasks "
                          f"{grid['tasks']}")
    for label, modes in ((grid.get("adapt") or {}).get("methods") or {}).items():
        if label not in grid["methods"]:
            raise ConfigError(f"grid {path}: adapt.methods names {label!r}, which is not one of the grid's methods")
        if set(modes) - set(FINETUNE_MODES):
            raise ConfigError(f"grid {path}: adapt.methods[{label!r}]: modes {modes}; "
                              f"valid: {', '.join(FINETUNE_MODES)}")
    for label, m in grid["methods"].items():
        if set(m) - METHOD_KEYS or "method" not in m:
            raise ConfigError(f"grid {path}: method {label!r}: keys {sorted(m)}; needs 'method', "
                              f"may have {sorted(METHOD_KEYS)}")
        for i, st in enumerate(m.get("stages") or []):
            if not isinstance(st, dict) or set(st) - STAGE_KEYS or st.get("mode") not in FINETUNE_MODES:
                raise ConfigError(f"grid {path}: method {label!r}: stages[{i}] is {st!r}; each stage is "
                                  f"{{mode: {' | '.join(FINETUNE_MODES)}, set: [...]}}")
        for key in ("stages", "preset"):
            if m.get(key) and not phases & OFFLINE:
                raise ConfigError(f"grid {path}: method {label!r}: '{key}' is for offline grids (phases collect / "
                                  "fit / evaluate / adapt)")
        if not isinstance(m.get("preset", []), list) or not all(isinstance(x, str) for x in m.get("preset", [])):
            raise ConfigError(f"grid {path}: method {label!r}: 'preset' is a list of preset names, got {m['preset']!r}")
    return grid


def _is_int(x) -> bool:
    return isinstance(x, int) and not isinstance(x, bool)


def check_types(grid: dict, path: Path) -> None:
    """Each value of a grid has the type expansion reads it as: names and `set` overrides are
    strings, lists are lists (a bare string would be read one character at a time), seeds and
    counts are integers (`seeds: [zero]`, `cpus_per_job: two` are refused). Raises ConfigError
    naming `path` and the key, e.g. "grid g.yaml: 'seeds' must be a list of integers >= 0"."""

    def need(ok: bool, key: str, value, want: str) -> None:
        if not ok:
            raise ConfigError(f"grid {path}: '{key}' must be {want}, got {value!r}")

    def strs(v) -> bool:
        return isinstance(v, list) and all(isinstance(x, str) for x in v)

    def scalars(v) -> bool:
        return isinstance(v, list) and all(isinstance(x, (str, int, float)) for x in v)

    def count(key: str, value, least: int) -> None:
        need(_is_int(value) and value >= least, key, value, f"an integer >= {least}")

    for key in ("name", "root"):
        if key in grid:
            need(isinstance(grid[key], str) and grid[key] != "", key, grid[key], "a non-empty string")
    for key in ("preset", "set", "tasks", "phases"):
        if key in grid:
            need(strs(grid[key]), key, grid[key], "a list of strings, e.g. [a, b]")
    if "tasks" in grid:
        need(all(grid["tasks"]), "tasks", grid["tasks"], "a list of task names")
    if "seeds" in grid:
        seeds = grid["seeds"]
        need(isinstance(seeds, list) and all(_is_int(x) and 0 <= x <= SEED_MAX for x in seeds), "seeds", seeds,
             f"a list of integers from 0 to {SEED_MAX}, e.g. [0, 1, 2]")
    if "variants" in grid:
        v = grid["variants"]
        need(strs(v) or (isinstance(v, dict) and all(isinstance(t, str) and strs(x) for t, x in v.items())),
             "variants", v, 'a list of variant names ("" = the plain task) or {task: [variants]}')
    if "cpus_per_job" in grid:
        count("cpus_per_job", grid["cpus_per_job"], 1)
    for section in ("pretrain", "finetune", "train", "fit", "evaluate", "collect", "adapt"):
        sec = grid.get(section)
        if sec is None:
            continue
        need(isinstance(sec, dict), section, sec, "a mapping, e.g. {set: [...]}")
        if "set" in sec:
            need(strs(sec["set"]), f"{section}.set", sec["set"], "a list of KEY=VALUE strings")
    if "mode" in (grid.get("finetune") or {}):
        need(isinstance(grid["finetune"]["mode"], str), "finetune.mode", grid["finetune"]["mode"], "a mode name")
    if "args" in (grid.get("evaluate") or {}):
        need(scalars(grid["evaluate"]["args"]), "evaluate.args", grid["evaluate"]["args"],
             "a list of `dreamsac evaluate` arguments")
    col = grid.get("collect") or {}
    for key, least in (("episodes", 1), ("seed", 0), ("size", 1), ("steps", 1)):
        if key in col:
            count(f"collect.{key}", col[key], least)
    if "policy" in col:
        need(isinstance(col["policy"], str), "collect.policy", col["policy"], "a policy name")
    ad = grid.get("adapt") or {}
    if "tasks" in ad:
        need(strs(ad["tasks"]), "adapt.tasks", ad["tasks"], "a list of the grid's tasks")
    if "variant" in ad:
        need(isinstance(ad["variant"], str) and ad["variant"] != "", "adapt.variant", ad["variant"],
             "a variant name")
    if "methods" in ad:
        need(isinstance(ad["methods"], dict) and all(strs(x) for x in ad["methods"].values()), "adapt.methods",
             ad["methods"], "a mapping {method label: [modes]}")
    if "methods" in grid:
        methods = grid["methods"]
        need(isinstance(methods, dict), "methods", methods, "a mapping {label: {method: ..., ...}}")
        for label, m in methods.items():
            need(isinstance(m, dict), f"methods[{label!r}]", m, "a mapping, e.g. {method: dreamsac}")
            for key in ("method", "explore", "mode", "share"):
                if key in m:
                    need(isinstance(m[key], str) and m[key] != "", f"methods[{label!r}].{key}", m[key],
                         "a non-empty string")
            if "set" in m:
                need(strs(m["set"]), f"methods[{label!r}].set", m["set"], "a list of KEY=VALUE strings")
            if "stages" in m:
                need(isinstance(m["stages"], list), f"methods[{label!r}].stages", m["stages"], "a list of stages")
                for i, st in enumerate(m["stages"]):
                    if isinstance(st, dict) and "set" in st:
                        need(strs(st["set"]), f"methods[{label!r}].stages[{i}].set", st["set"],
                             "a list of KEY=VALUE strings")


def _slug(text: str) -> str:
    return "".join(c if c.isalnum() or c in "-_." else "_" for c in text.replace("+", "_")).strip("_")


def _variants(grid: dict, task: str) -> list[str]:
    """The grid's variants for `task`: a list for every task or a {task: list} mapping; those
    not defined for the task are left out."""
    spec = grid.get("variants", [""])
    listed = spec.get(task, [""]) if isinstance(spec, dict) else spec
    return [v for v in listed if not v or v in variants_for(task)]


def expand(grid: dict, root: Path) -> list[Job]:
    """The jobs of a grid, dependencies before dependants."""
    phases = set(grid.get("phases", ONLINE))
    if phases & OFFLINE:
        return expand_offline(grid, root)
    common = [*(["--preset", *grid["preset"]] if grid.get("preset") else [])]
    base_set = [str(x) for x in grid.get("set", [])]
    stage = lambda name, key="set": [str(x) for x in (grid.get(name) or {}).get(key, [])]  # noqa: E731
    jobs: dict[str, Job] = {}

    def add(job: Job) -> Job:
        return jobs.setdefault(job.id, job)

    def evaluate(run_job: Job) -> None:
        if "evaluate" in phases:
            add(eval_job(grid, run_job, jobs))

    for task in grid["tasks"]:
        for label, m in grid["methods"].items():
            for seed in grid["seeds"]:
                where = f"{_slug(task)}/{{}}/seed{seed}"
                meta = {"label": label, "task": task, "seed": int(seed)}
                mset = [str(x) for x in m.get("set", [])]
                explore = m.get("explore")
                for variant in _variants(grid, task):
                    vflag = ["--variant", variant] if variant else []
                    if explore:  # pretrain (shared with `share`), then adapt to the target
                        owner = m.get("share", label)
                        pv = variant if variant in OWN_TRAIN_SPLIT else ""
                        pid = where.format(_slug(owner)) + f"/pretrain{'_' + pv if pv else ''}"
                        pre = Job(pid, ["pretrain", "--env", task, "--method", m["method"], "--explore", explore,
                                        "--seed", str(seed), "--logdir", str(root / pid), *common,
                                        *(["--variant", pv] if pv else []), "--set", *base_set, *mset,
                                        *stage("pretrain")],
                                  root / pid, meta={**meta, "label": owner, "phase": "pretrain", "variant": pv})
                        if "pretrain" in phases:
                            pre = add(pre)
                            evaluate(pre)
                        if "finetune" in phases:
                            fid = where.format(_slug(label)) + f"/finetune_{variant or 'id'}"
                            mode = m.get("mode", (grid.get("finetune") or {}).get("mode", "finetune"))
                            add(Job(fid, ["finetune", "--from", str(root / pid), "--env", task, "--mode", mode,
                                          "--seed", str(seed), "--logdir", str(root / fid), *common, *vflag,
                                          "--set", *base_set, *stage("finetune")],
                                    root / fid, deps=[pid] if pid in jobs else [],
                                    meta={**meta, "phase": "finetune", "variant": variant}))
                    elif "train" in phases:  # the oracle: trained on the target task from scratch
                        tid = where.format(_slug(label)) + f"/train_{variant or 'id'}"
                        split = ["--split", "test"] if variant else []
                        job = add(Job(tid, ["train", "--env", task, "--method", m["method"], "--seed", str(seed),
                                            "--logdir", str(root / tid), *common, *vflag, *split,
                                            "--set", *base_set, *mset, *stage("train")],
                                      root / tid, meta={**meta, "phase": "train", "variant": variant}))
                        evaluate(job)
    return list(jobs.values())


def eval_job(grid: dict, run_job: Job, jobs: dict[str, Job]) -> Job:
    """`dreamsac evaluate` of a run job, with the grid's `evaluate.args`; it waits for the run
    when the run is itself a job of the grid."""
    args = [str(a) for a in (grid.get("evaluate") or {}).get("args", [])]
    return Job(run_job.id + "/eval", ["evaluate", str(run_job.run), *args], run_job.run,
               deps=[run_job.id] if run_job.id in jobs else [], meta={**run_job.meta, "phase": "evaluate"},
               resumable=False)


def expand_offline(grid: dict, root: Path) -> list[Job]:
    """The offline study: per task one dataset (`collect`), per task, method and seed one world
    model fitted on it (`fit`) and evaluated (`evaluate`); then (`adapt`) each listed method and
    mode fine-tunes its fitted models on a dataset of the variant's test split, scored every
    `train.curve_every` updates into curve.jsonl. The grid's sections:

        collect: {episodes: 60, seed: 0, size: 64}          # random actions, one dataset per task
                                                            # (steps: N caps the episode length)
        fit:     {set: [train.updates=1000]}                # world-model updates
        adapt:   {tasks: [probe:pendulum], variant: gravity,
                  methods: {DreamSAC: [finetune, finetune-wm], DreamerV3: [finetune-wm]},
                  set: [train.updates=400, train.curve_every=50]}

    A method may be fitted in `stages` (dreamsac/grids/probe_staged.yaml): its `fit` job is
    followed by `fit --from PREV --mode MODE` on the same dataset, one per stage, with the
    method's and the stage's overrides; the last stage is the method's fit (evaluated, adapted,
    reported), the earlier ones are phase "stage" and left out of the report:

        methods:
          DreamSAC black box, staged:
            method: dreamsac
            set: [dreamsac.dynamics=mlp, train.updates=1000]
            stages:
              - {mode: finetune-h, set: [train.updates=600, model.latent_overshoot=16]}
              - {mode: finetune-wm, set: [train.updates=200, model.overshoot=16]}
    """
    phases = set(grid.get("phases", ONLINE))
    common = [*(["--preset", *grid["preset"]] if grid.get("preset") else [])]
    base_set = [str(x) for x in grid.get("set", [])]
    col = grid.get("collect") or {}
    ad = grid.get("adapt") or {}
    stage = lambda name: [str(x) for x in (grid.get(name) or {}).get("set", [])]  # noqa: E731
    jobs: dict[str, Job] = {}

    def add(job: Job) -> Job:
        return jobs.setdefault(job.id, job)

    def data_job(task: str, variant: str = "") -> Job:
        did = f"data/{_slug(task)}{'_' + _slug(variant) if variant else ''}"
        argv = ["collect", "--env", task, "--out", str(root / did), "--episodes", str(col.get("episodes", 60)),
                "--seed", str(col.get("seed", 0)), "--size", str(col.get("size", 64)),
                *(["--steps", str(col["steps"])] if col.get("steps") else []),
                *(["--policy", str(col["policy"])] if col.get("policy") else []),
                *(["--variant", variant, "--split", "test"] if variant else [])]
        job = Job(did, argv, root / did, meta={"task": task, "variant": variant, "phase": "collect"}, resumable=False)
        return add(job) if "collect" in phases else job

    def refit_argv(jid: str, source: Job, mode: str, data: Job, task: str, seed, sets: list[str],
                   extra: tuple = ()) -> list[str]:
        """`fit --from SOURCE --mode MODE` on `data`: a stage of a staged method, or an adaptation."""
        return ["fit", "--from", str(source.run), "--mode", mode, "--data", str(data.run), "--env", task, *extra,
                "--seed", str(seed), "--logdir", str(root / jid), *common, "--set", *base_set, *sets]

    def presets(m: dict) -> list[str]:
        """The grid's presets, then the method's own (`preset:` of a method, offline grids)."""
        both = [*grid.get("preset", []), *m.get("preset", [])]
        return ["--preset", *both] if both else []

    for task in grid["tasks"]:
        data = data_job(task)
        for label, m in grid["methods"].items():
            mset = [str(x) for x in m.get("set", [])]
            stages = m.get("stages") or []
            for seed in grid["seeds"]:
                where = f"{_slug(task)}/{_slug(label)}/seed{seed}"
                meta = {"label": label, "task": task, "seed": int(seed), "variant": "", "phase": "train"}
                chain = [Job(f"{where}/fit", ["fit", "--data", str(data.run), "--env", task, "--method", m["method"],
                                              "--seed", str(seed), "--logdir", str(root / where / "fit"), *presets(m),
                                              "--set", *base_set, *mset, *stage("fit")],
                             root / where / "fit", deps=[data.id] if data.id in jobs else [],
                             meta={**meta, "phase": "stage"} if stages else meta)]
                # a staged method: each stage adapts the previous one's world model on the same data;
                # the last stage is the method's fit, evaluated and adapted
                for k, st in enumerate(stages, 1):
                    sid = f"{where}/fit_stage{k}"
                    chain.append(Job(sid, refit_argv(sid, chain[-1], st["mode"], data, task, seed,
                                                     [*mset, *[str(x) for x in st.get("set", [])]]),
                                     root / sid, deps=[chain[-1].id] if "fit" in phases else [],
                                     meta={**meta, "phase": "train" if k == len(stages) else "stage", "stage": k}))
                if "fit" in phases:
                    chain = [add(job) for job in chain]
                    if "evaluate" in phases:
                        add(eval_job(grid, chain[-1], jobs))
                fit = chain[-1]
                modes = (ad.get("methods") or {}).get(label, [])
                if "adapt" not in phases or task not in ad.get("tasks", []) or not modes:
                    continue
                variant = ad.get("variant", "gravity")
                vdata = data_job(task, variant)
                for mode in modes:
                    aid = f"{where}/adapt_{_slug(variant)}_{mode}"
                    add(Job(aid, refit_argv(aid, fit, mode, vdata, task, seed, [str(x) for x in ad.get("set", [])],
                                            extra=("--variant", variant, "--split", "test")),
                            root / aid, deps=[d for d in (fit.id, vdata.id) if d in jobs],
                            meta={**meta, "label": f"{label} ({mode})", "variant": variant, "phase": "adapt",
                                  "mode": mode}))
    return list(jobs.values())


# ----------------------------------------------------------------------------- running
def _status_file(root: Path, job: Job) -> Path:
    return root / "_status" / (_slug(job.id.replace("/", "__")) + ".json")


def _log_file(root: Path, job: Job) -> Path:
    return root / "_logs" / (_slug(job.id.replace("/", "__")) + ".log")


def status(root: Path, job: Job) -> str | None:
    f = _status_file(root, job)
    return json.loads(f.read_text())["status"] if f.exists() else None


def _normal_priority() -> None:
    """Ray runs its workers at nice 15, which a job would inherit; on a shared machine that
    starves it. Ask for the normal priority back (allowed for root; otherwise keep nice 15)."""
    try:
        os.setpriority(os.PRIO_PROCESS, 0, 0)
    except (PermissionError, OSError):
        pass


INTERRUPTED = (128 + 2, 128 + 15)  # a run stopped by SIGINT / SIGTERM (checkpointed; resumed next time)


class SweepInterrupted(SystemExit):
    """`sweep --local` stopped by a signal, after its running job stopped and was recorded
    `interrupted`. A SystemExit with code 128 + `signum`, so that `cli.main` lets it through and
    the shell sees 143 / 130 / 129; `result` holds run_sweep's counts."""

    def __init__(self, signum: int, result: dict):
        super().__init__(128 + int(signum))
        self.signum = int(signum)
        self.result = result


class _StopSignals:
    """SIGTERM, SIGINT and SIGHUP while `sweep --local` runs (installed in the main thread only;
    a signal the process was started ignoring, as under nohup, stays ignored). The first one is
    remembered in `signum` (the sweep starts no further job) and each one is forwarded to the
    running job's process group: SIGTERM and SIGINT as they are, SIGHUP as SIGTERM; the third
    and later ones kill the group (SIGKILL), for a job that does not stop.

    The job's pid: `run_job` starts the job through `subprocess.call` (which does not tell it)
    with `job_setup()` as its preexec_fn; that runs in the job's process after the fork and
    writes the process's pid into a pipe, read here when a signal comes. A signal that comes
    while the job is being forked waits up to a second for the pid; one that came before the
    fork is seen by the job's process itself, which then exits 128 + it before it execs."""

    NAMES = ("SIGTERM", "SIGINT", "SIGHUP")

    def __init__(self):
        self.signum: int | None = None   # the first signal: the sweep stops and exits 128 + it
        self.count = 0                   # signals so far
        self._old: dict = {}
        self._pid: int | None = None     # the running job's pid (the leader of its process group)
        self._pipe: tuple[int, int] | None = None

    def __enter__(self) -> "_StopSignals":
        for name in self.NAMES:
            sig = getattr(signal, name, None)
            if sig is None or signal.getsignal(sig) is signal.SIG_IGN:
                continue
            self._old[sig] = signal.signal(sig, self._on_signal)
        return self

    def __exit__(self, *exc) -> None:
        for sig, handler in self._old.items():
            signal.signal(sig, signal.SIG_DFL if handler is None else handler)

    @property
    def name(self) -> str:
        return signal.Signals(self.signum).name if self.signum else ""

    def _on_signal(self, signum: int, _frame) -> None:
        self.count += 1
        if self.signum is None:
            self.signum = signum
        pid = self._job_pid()
        if pid is None:
            return  # no job running: the sweep stops before it starts the next one
        forward = signal.SIGKILL if self.count >= 3 else signal.SIGTERM if signum == getattr(signal, "SIGHUP", -1) \
            else signum
        try:
            os.killpg(pid, forward)
        except (ProcessLookupError, PermissionError):
            pass  # it has exited already

    def _job_pid(self) -> int | None:
        if self._pid is None and self._pipe is not None:
            if select.select([self._pipe[0]], [], [], 1.0)[0]:
                text = os.read(self._pipe[0], 32).decode(errors="replace").strip()
                self._pid = int(text) if text.isdigit() else None
        return self._pid

    @contextlib.contextmanager
    def job(self):
        """While `run_job` runs one job: -> the job process's preexec_fn (see the class)."""
        read, write = os.pipe()

        def job_setup() -> None:  # in the job's process, between fork and exec
            _normal_priority()
            if self.signum is not None:  # a signal came before the fork: do not start the job
                os._exit(128 + self.signum)
            os.write(write, str(os.getpid()).encode())

        self._pipe, self._pid = (read, write), None
        try:
            yield job_setup
        finally:
            self._pipe, self._pid = None, None
            os.close(read)
            os.close(write)


def run_job(job: Job, root: str, cpus: int, signals: _StopSignals | None = None) -> dict:
    """Run one job as a `dreamsac` subprocess (here or on a Ray worker); returns its record.
    With `signals` (`sweep --local`) the job runs in its own session and the sweep's signals are
    forwarded to it (`_StopSignals`); a job that then exits other than 0 is `interrupted`."""
    root = Path(root)
    argv = list(job.argv)
    if argv[0] == "collect" and job.run.is_dir() and any(job.run.glob("*.npz")):
        # a dataset is renamed into place only when complete: one that exists is done (e.g. the
        # sweep stopped between the rename and the status file, or it was collected by hand)
        record = {"job": job.id, "status": "done", "rc": 0, "log": "", "seconds": 0.0, "argv": argv,
                  "note": "the dataset exists"}
        f = _status_file(root, job)
        f.parent.mkdir(parents=True, exist_ok=True)
        atomic_write_text(f, json.dumps(record, indent=2) + "\n")
        return record
    if job.resumable and any((job.run / f).exists() for f in ("checkpoint.pt", "checkpoint.prev.pt")):
        argv = [argv[0], "--logdir", str(job.run), "--resume"]  # interrupted earlier: continue it
    elif job.resumable and job.run.exists() and holds_run(job.run):
        argv.append("--overwrite")  # it stopped before its first checkpoint: nothing to continue
    log = _log_file(root, job)
    log.parent.mkdir(parents=True, exist_ok=True)
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONDONTWRITEBYTECODE", "PYTHONBREAKPOINT")}
    env.update(OMP_NUM_THREADS=str(cpus), MKL_NUM_THREADS=str(cpus))
    start = time.time()
    with open(log, "a") as fh:
        fh.write(f"$ dreamsac {' '.join(argv)}\n")
        fh.flush()
        cmd = [sys.executable, "-m", "dreamsac.cli", *argv]
        if signals is None:  # a Ray worker: the job stays in the worker's process group
            rc = subprocess.call(cmd, stdout=fh, stderr=subprocess.STDOUT, env=env, preexec_fn=_normal_priority)
        else:  # its own session: a terminal's Ctrl-C reaches the sweep, which forwards it once
            with signals.job() as job_setup:
                rc = subprocess.call(cmd, stdout=fh, stderr=subprocess.STDOUT, env=env, start_new_session=True,
                                     preexec_fn=job_setup)
    if rc == 0 and job.resumable:
        atomic_write_text(job.run / "job.json", json.dumps(job.meta, indent=2) + "\n")
    stopped = signals is not None and signals.signum is not None  # the sweep's signal, forwarded to the job
    state = "done" if rc == 0 else "interrupted" if rc in INTERRUPTED or stopped else "failed"
    record = {"job": job.id, "status": state, "rc": rc, "log": str(log),
              "seconds": round(time.time() - start, 1), "argv": argv}
    if stopped and rc != 0:
        record["signal"] = signals.signum
    f = _status_file(root, job)
    f.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(f, json.dumps(record, indent=2) + "\n")
    return record


def _tail(path: str, n: int = 15) -> str:
    try:
        return "\n".join(Path(path).read_text().splitlines()[-n:])
    except OSError:
        return "(no log)"


def run_sweep(grid_path: str | Path, root: Path | None = None, local: bool = False, address: str | None = None,
              dry_run: bool = False, echo=print) -> dict:
    """Run every job of the grid not yet done; returns counts and the failed records. With
    `local`, SIGTERM / SIGINT / SIGHUP stop the sweep after its running job has stopped (the
    module docstring): it raises `SweepInterrupted` (exit 128 + the signal) after one line on
    stderr."""
    grid_arg = str(grid_path)
    grid_path = find_grid(grid_arg)
    grid = load_grid(grid_path)
    root = Path(root or grid.get("root") or f"runs/sweep_{grid.get('name', grid_path.stem)}").resolve()
    jobs = expand(grid, root)
    offline = bool(set(grid.get("phases", ONLINE)) & OFFLINE)
    cpus = int(grid.get("cpus_per_job", 1))
    done = {j.id for j in jobs if status(root, j) == "done"}
    todo = [j for j in jobs if j.id not in done]
    echo(f"sweep {grid_path.name}: {len(jobs)} jobs, {len(done)} already done, {len(todo)} to run; root {root}")
    if dry_run:
        for j in todo:
            echo(f"  {j.id}: dreamsac {' '.join(j.argv)}")
        return {"jobs": len(jobs), "skipped": len(done), "ran": 0, "failed": [], "blocked": [], "root": str(root),
                "offline": offline}
    failed, blocked, ran = [], [], 0

    def finished(rec: dict) -> None:
        nonlocal ran
        ran += 1
        if rec["status"] == "done":
            done.add(rec["job"])
            echo(f"  done    {rec['job']} ({rec['seconds']} s)")
        elif rec["status"] == "interrupted":
            failed.append(rec)
            echo(f"  INTERRUPTED {rec['job']} (exit {rec['rc']}); a rerun of the sweep resumes it from its last "
                 "checkpoint (or runs it again if it has none)")
        else:
            failed.append(rec)
            echo(f"  FAILED  {rec['job']} (exit {rec['rc']}); log {rec['log']}:\n{_tail(rec['log'])}")

    pending = list(todo)
    bad = set()

    def ready_jobs() -> list[Job]:
        out = []
        for j in list(pending):
            if any(d in bad for d in j.deps):
                pending.remove(j)
                bad.add(j.id)
                blocked.append(j.id)
                echo(f"  skipped {j.id}: a job it needs failed")
            elif all(d in done for d in j.deps):
                out.append(j)
        return out

    if local:
        # signals are handled in the main thread only (signal.signal's rule); elsewhere a job runs as on Ray
        main = threading.current_thread() is threading.main_thread()
        signals = _StopSignals() if main else None
        with signals or contextlib.nullcontext():
            while pending and not (signals and signals.signum):
                ready = ready_jobs()
                if not ready:
                    break
                for j in ready:
                    if signals and signals.signum:
                        break
                    pending.remove(j)
                    rec = run_job(j, str(root), cpus, signals)
                    finished(rec)
                    if rec["status"] != "done":
                        bad.add(j.id)
            if signals and signals.signum:
                stopped = [r["job"] for r in failed if r.get("signal")]
                result = {"jobs": len(jobs), "skipped": len(jobs) - len(todo), "ran": ran, "failed": failed,
                          "blocked": [j.id for j in pending], "root": str(root), "offline": offline}
                echo(f"sweep stopped by {signals.name}: {ran} ran, {len(done)} done in all, {len(failed)} failed "
                     f"or interrupted, {len(pending)} not started")
                again = f"dreamsac sweep {shlex.quote(grid_arg)} --local --root {shlex.quote(str(root))}"
                try:
                    print(f"dreamsac sweep: interrupted by {signals.name}"
                          f"{' (' + ', '.join(stopped) + ' stopped, recorded interrupted)' if stopped else ''}; "
                          f"to resume, rerun the same command (done jobs are skipped): {again}", file=sys.stderr)
                except OSError:  # e.g. the terminal hung up (SIGHUP)
                    pass
                raise SweepInterrupted(signals.signum, result)
    else:
        try:
            import ray
        except ImportError as err:
            raise RuntimeError("Ray is not installed: pip install 'dreamsac[sweep]' (or -c constraints.txt), "
                               "or run the jobs one after another with `dreamsac sweep --local`") from err
        ray.init(address=address, include_dashboard=False, log_to_driver=False,
                 **({} if address else {"num_cpus": os.cpu_count()}))
        remote = ray.remote(num_cpus=cpus)(run_job)
        running = {}
        try:
            while pending or running:
                for j in ready_jobs():
                    pending.remove(j)
                    running[remote.remote(j, str(root), cpus)] = j
                if not running:
                    break
                finished_refs, _ = ray.wait(list(running), num_returns=1)
                for ref in finished_refs:
                    j = running.pop(ref)
                    try:
                        rec = ray.get(ref)
                    except Exception as err:  # the worker itself died
                        rec = {"job": j.id, "status": "failed", "rc": -1, "log": str(_log_file(root, j)),
                               "seconds": 0, "error": repr(err)}
                    finished(rec)
                    if rec["status"] != "done":
                        bad.add(j.id)
        finally:
            ray.shutdown()
    for j in pending:  # unreachable only if a dependency is missing from the grid
        blocked.append(j.id)
    echo(f"sweep finished: {ran} ran, {len(done)} done in all, {len(failed)} failed, {len(blocked)} skipped")
    return {"jobs": len(jobs), "skipped": len(jobs) - len(todo), "ran": ran, "failed": failed, "blocked": blocked,
            "root": str(root), "offline": offline}
