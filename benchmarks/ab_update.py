"""A/B of the training update between two versions of the code, side by side in one run.

    python benchmarks/ab_update.py --before HEAD~1 --methods dreamsac dreamerv3 --rounds 3
    python benchmarks/ab_update.py --before HEAD --after WORKTREE --preset tiny --threads 1

`--before` and `--after` are git revisions (checked out into temporary worktrees) or the word
WORKTREE for the current files. Every round times each (version, method) once, alternating,
each in a fresh subprocess run inside that version's tree (so it imports that `dreamsac`;
checked) with the order of the two versions swapped every other round, and runs
`--warmup` + `--repeats` updates of `benchmarks/bench_update.py`'s synthetic batch. Prints JSON:
the median seconds per update of every run, and per method the after / before ratio of each
round with their median, min and max. Nothing is asserted.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent

CHILD = """
import json, statistics, sys, time
import numpy as np, torch
sys.path.insert(0, {bench!r})
from bench_update import synthetic_batch
from dreamsac.agent import Agent
from dreamsac.config import load_config
torch.set_num_threads({threads})
cfg = load_config({presets!r}, ["method={method}", "replay.batch={B}", "replay.length={T}", "device=cpu", *{over!r}])
agent = Agent({{"image": (64, 64, 3)}}, 6, cfg, "cpu")
batch = synthetic_batch({B}, {T}, 6, np.random.default_rng(0))
times = []
for i in range({warmup} + {repeats}):
    t = time.perf_counter(); agent.train_step(batch); times.append(time.perf_counter() - t)
print(json.dumps({{"median": statistics.median(times[{warmup}:]), "file": __import__("dreamsac").__file__}}))
"""


def checkout(rev: str, side: str, tmp: Path) -> Path:
    if rev == "WORKTREE":
        return ROOT
    path = tmp / side
    subprocess.run(["git", "-C", str(ROOT), "worktree", "add", "--detach", "-f", str(path), rev],
                   check=True, capture_output=True)
    return path


def describe(rev: str) -> dict:
    """The commit a side ran, and for WORKTREE whether uncommitted changes were included."""
    git = ["git", "-C", str(ROOT)]
    head = subprocess.run([*git, "rev-parse", "HEAD" if rev == "WORKTREE" else rev],
                          capture_output=True, text=True).stdout.strip()
    out = {"rev": rev, "commit": head}
    if rev == "WORKTREE":
        out["uncommitted_changes"] = bool(subprocess.run([*git, "status", "--porcelain", "--untracked-files=no"],
                                                         capture_output=True, text=True).stdout.strip())
    return out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--before", default="HEAD")
    p.add_argument("--after", default="WORKTREE")
    p.add_argument("--methods", nargs="+", default=["dreamsac", "dreamerv3"])
    p.add_argument("--preset", nargs="*", default=["tiny"])
    p.add_argument("--set", nargs="*", default=[], dest="overrides")
    p.add_argument("--batch", type=int, default=16)
    p.add_argument("--length", type=int, default=64)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--warmup", type=int, default=1)
    p.add_argument("--repeats", type=int, default=2)
    p.add_argument("--rounds", type=int, default=3)
    args = p.parse_args()
    runs, ratios = [], {m: [] for m in args.methods}
    with tempfile.TemporaryDirectory() as tmp:
        trees = {}
        try:
            for side, rev in (("before", args.before), ("after", args.after)):
                trees[side] = checkout(rev, side, Path(tmp))
            for r in range(args.rounds):
                for method in args.methods:
                    sec = {}
                    order = list(trees.items())
                    for version, tree in (order if r % 2 == 0 else order[::-1]):  # alternate who goes first
                        code = CHILD.format(bench=str(tree / "benchmarks"), threads=args.threads,
                                            presets=args.preset, method=method, B=args.batch,
                                            T=args.length, over=args.overrides, warmup=args.warmup,
                                            repeats=args.repeats)
                        env = {**os.environ, "PYTHONPATH": str(tree)}
                        out = subprocess.run([sys.executable, "-c", code], env=env, check=True, cwd=tree,
                                             capture_output=True, text=True).stdout
                        res = json.loads(out.strip().splitlines()[-1])
                        assert res["file"].startswith(str(tree)), res["file"]  # the right version ran
                        sec[version] = res["median"]
                        runs.append({"round": r, "version": version, "method": method, "sec_per_update": res["median"]})
                    ratios[method].append(sec["after"] / sec["before"])
        finally:
            for version, tree in trees.items():
                if tree != ROOT:
                    subprocess.run(["git", "-C", str(ROOT), "worktree", "remove", "--force", str(tree)],
                                   capture_output=True)
    print(json.dumps({"benchmark": "ab_update", "before": describe(args.before), "after": describe(args.after),
                      "preset": args.preset, "overrides": args.overrides, "batch": [args.batch, args.length],
                      "threads": args.threads, "runs": runs,
                      "after_over_before": {m: {"rounds": v, "median": statistics.median(v), "min": min(v),
                                                "max": max(v)} for m, v in ratios.items()}}, indent=2))


if __name__ == "__main__":
    main()
