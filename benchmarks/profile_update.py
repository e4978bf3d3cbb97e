"""Profile one training update (world model + actor-critic) and print the top operators as JSON.

    python benchmarks/profile_update.py --method dreamsac --preset tiny --batch 16 --length 64 \\
        --threads 1 --out docs/results/perf/profile_dreamsac_tiny.json

Runs `--warmup` updates, then profiles one with torch.profiler and times `--repeats` more.
Prints (and writes with --out) seconds per update (median, min, max), the profiled total, the
wall time of each phase of the update (`optim.PHASES`: world-model forward, its backward and
step, imagination with the actor-critic losses, their backward and steps, energy metrics), and
the top operators by self CPU time (name, calls, self seconds, share). Nothing is asserted.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).parent))
from bench_update import synthetic_batch  # noqa: E402
from torch.profiler import profile

from dreamsac.agent import Agent
from dreamsac.config import load_config
from dreamsac.logger import print_json
from dreamsac.optim import PHASES


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--method", default="dreamsac")
    p.add_argument("--preset", nargs="*", default=["tiny"])
    p.add_argument("--set", nargs="*", default=[], dest="overrides")
    p.add_argument("--batch", type=int, default=16)
    p.add_argument("--length", type=int, default=64)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--warmup", type=int, default=2)
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--top", type=int, default=15)
    p.add_argument("--out", type=Path)
    args = p.parse_args()

    torch.set_num_threads(args.threads)
    cfg = load_config(args.preset, [f"method={args.method}", f"replay.batch={args.batch}",
                                    f"replay.length={args.length}", "device=cpu", *args.overrides])
    agent = Agent({"image": (64, 64, 3)}, 6, cfg, "cpu")
    batch = synthetic_batch(args.batch, args.length, 6, np.random.default_rng(0))
    for _ in range(args.warmup):
        agent.train_step(batch)
    with profile() as prof:
        agent.train_step(batch)
    times = []
    for _ in range(args.repeats):
        t = time.perf_counter()
        agent.train_step(batch)
        times.append(time.perf_counter() - t)
    events = sorted(prof.key_averages(), key=lambda e: e.self_cpu_time_total, reverse=True)
    total = sum(e.self_cpu_time_total for e in events) / 1e6
    top = [{"op": e.key, "calls": e.count, "self_s": round(e.self_cpu_time_total / 1e6, 4),
            "share": round(e.self_cpu_time_total / 1e6 / total, 4)} for e in events[:args.top]]
    # a phase's wall time: its range's CPU total (ranges are not nested in each other)
    phases = {e.key: round(e.cpu_time_total / 1e6, 3) for e in prof.key_averages() if e.key in PHASES}
    out = {"method": args.method, "preset": args.preset, "overrides": args.overrides,
           "batch": [args.batch, args.length], "threads": args.threads,
           "sec_per_update_median": statistics.median(times), "sec_per_update_min": min(times),
           "sec_per_update_max": max(times), "profiled_self_cpu_s": round(total, 3), "phases_s": phases, "top_ops": top,
           "torch": torch.__version__}
    print_json(out, args.out)


if __name__ == "__main__":
    main()
