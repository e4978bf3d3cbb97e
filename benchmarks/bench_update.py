"""Seconds per training update (world model + actor-critic) and peak memory, per method and size.

    python benchmarks/bench_update.py --methods dreamerv3 dreamsac --sizes tiny 12m \\
        --batch 16 --length 64 --repeats 5
    python benchmarks/bench_update.py --methods dreamsac dreamsac@model.loss_scales.vr=0 ...

A method may carry overrides after `@` (comma-separated), e.g. `dreamsac@model.loss_scales.vr=0`
to measure the cost of L_vr; ratios are then also given against that variant.

    python benchmarks/bench_update.py --match dreamerv3-torch --methods dreamerv3 --threads 2

`--match dreamerv3-torch` is NM512/dreamerv3-torch's default model (configs.yaml `defaults`:
deter, hidden and units 512, CNN depth 32, 2-layer heads, 32 x 32 latents, 255 bins, backprop
actor; 15.69M world-model parameters on both sides) at its batch of 16 x 64: size `dv3torch`.
To compare, time that repository's own update on the same machine in the same sitting
(docs/performance.md says how it was done).

Each (method, size, precision) runs in its own subprocess on synthetic replay batches, so peak
memory is that variant's alone: peak resident set size on CPU, `torch.cuda.max_memory_allocated`
on GPU. Reported per variant: median, min and max seconds per update over `--repeats` timed
updates (after `--warmup`), trainable parameters, peak memory, and for dreamsac the share of
one profiled update spent inside `hamiltonian_grads` (forward and input-gradient of H in the
integrators; the backward through those graphs is not included). Ratios dreamsac / dreamerv3
and bf16 / fp32 are computed from medians of the same run; with --rounds R every variant runs R
times interleaved and each ratio is reported as median, min and max over the rounds. FLOPs of
one update are counted with torch.utils.flop_counter (matmuls and convolutions, forward and
backward) and divided by the median time: the achieved TFLOP/s, also as a share of a 2048^3
dense matmul measured in the same process and precision. The targets of issue 16 (`TARGETS`:
time ratio <= 1.6, memory ratio <= 1.3, FLOP share >= 30%, DreamerV3 at the dreamerv3-torch
size <= 4 s and 3 GB, DreamSAC at batch 50 x 64 <= 15 s and 5 GB) are printed with each
measurement under "checks". Nothing is asserted.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import platform
import resource
import statistics
import subprocess
import sys
import time

import numpy as np
import torch
from torch.profiler import ProfilerActivity, profile
from torch.utils._python_dispatch import TorchDispatchMode
from torch.utils.flop_counter import flop_registry

from dreamsac.agent import Agent
from dreamsac.config import load_config


def synthetic_batch(B: int, T: int, A: int, rng: np.random.Generator) -> dict[str, np.ndarray]:
    batch = {
        "image": rng.integers(0, 256, (B, T, 64, 64, 3), dtype=np.uint8),
        "action": rng.uniform(-1, 1, (B, T, A)).astype(np.float32),
        "reward": rng.normal(size=(B, T)).astype(np.float32),
        "is_first": np.zeros((B, T), bool),
        "is_terminal": np.zeros((B, T), bool),
    }
    batch["is_first"][:, 0] = True
    return batch


class FlopCount(TorchDispatchMode):
    """torch.utils.flop_counter's formulas without its module tracker, whose backward hooks
    cannot run inside the autograd.grad calls of the Hamiltonian integrators."""

    def __init__(self):
        super().__init__()
        self.flops = 0

    def __torch_dispatch__(self, func, types, args=(), kwargs=None):
        kwargs = kwargs or {}
        out = func(*args, **kwargs)
        formula = flop_registry.get(func._overloadpacket)
        if formula is not None:
            self.flops += formula(*args, **kwargs, out_val=out)
        return out


def dense_matmul_tflops(device: str, precision: str, n: int = 2048, repeats: int = 5) -> float:
    """TFLOP/s of an n x n x n matmul in the same process and precision: the machine's limit."""
    a = torch.randn(n, n, device=device)
    b = torch.randn(n, n, device=device)
    ctx = (torch.autocast(torch.device(device).type, dtype=torch.bfloat16) if precision == "bfloat16"
           else contextlib.nullcontext())
    times = []
    with ctx:
        for _ in range(repeats + 1):
            if device.startswith("cuda"):
                torch.cuda.synchronize()
            t = time.perf_counter()
            (a @ b).sum().item()
            times.append(time.perf_counter() - t)
    return 2 * n ** 3 / statistics.median(times[1:]) / 1e12


# --match NAME: a peer codebase's default model and batch, as sizes/batch/length/overrides
MATCHES = {
    "dreamerv3-torch": {"sizes": ["dv3torch"], "batch": 16, "length": 64,
                        "overrides": ["model.stoch=32", "model.classes=32", "model.bins=255",
                                      "behavior.actor_grad=dynamics"]},
}


def run_variant(variant: str, size: str, precision: str, B: int, T: int, warmup: int, repeats: int,
                device: str, preset: str, overrides: list[str] = ()) -> dict:
    method, _, extra = variant.partition("@")
    presets = [preset] if preset else []
    cfg = load_config(presets, [f"method={method}", f"model.size={size}", f"precision={precision}",
                                f"device={device}", f"replay.batch={B}", f"replay.length={T}",
                                *overrides, *[o for o in extra.split(",") if o]])
    agent = Agent({"image": (64, 64, 3)}, 6, cfg, device)
    batch = synthetic_batch(B, T, 6, np.random.default_rng(0))
    times = []
    for i in range(warmup + repeats):
        start = time.perf_counter()
        agent.train_step(batch)  # returns python floats: includes the device sync
        if i >= warmup:
            times.append(time.perf_counter() - start)
    out = {"method": variant, "size": size, "precision": precision, "batch": [B, T], "preset": preset,
           "params_M": round(sum(p.numel() for p in agent.parameters() if p.requires_grad) / 1e6, 2),
           "sec_per_update_median": statistics.median(times), "sec_per_update_min": min(times),
           "sec_per_update_max": max(times), "repeats": repeats}
    if device.startswith("cuda"):
        out["peak_memory_MB"] = torch.cuda.max_memory_allocated() / 2**20
    else:
        out["peak_memory_MB"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    with FlopCount() as counter:  # FLOPs of matmuls and convolutions, forward and backward
        agent.train_step(batch)
    out["gflop_per_update"] = counter.flops / 1e9
    out["achieved_tflops"] = out["gflop_per_update"] / 1e3 / out["sec_per_update_median"]
    out["dense_matmul_tflops"] = dense_matmul_tflops(device, precision)
    out["share_of_dense_matmul"] = out["achieved_tflops"] / out["dense_matmul_tflops"]
    if agent.wm.dynamics.hamiltonian is not None:
        with profile(activities=[ProfilerActivity.CPU]) as prof:
            start = time.perf_counter()
            agent.train_step(batch)
            total = time.perf_counter() - start
        h = sum(e.cpu_time_total for e in prof.key_averages() if e.key == "hamiltonian_grads") / 1e6
        out["hamiltonian_grads_share"] = h / total
    return out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--methods", nargs="+", default=["dreamerv3", "dreamsac"])
    p.add_argument("--sizes", nargs="+", default=["tiny", "12m"])
    p.add_argument("--precisions", nargs="+", default=["float32", "bfloat16"])
    p.add_argument("--batch", type=int, default=16)
    p.add_argument("--length", type=int, default=64)
    p.add_argument("--warmup", type=int, default=1)
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--preset", default="", help="a preset applied first (e.g. tiny for tiny dreamsac slots)")
    p.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    p.add_argument("--rounds", type=int, default=1,
                   help="run every variant this many times, interleaved; ratios are then given as "
                        "median, min and max over rounds (side by side on a noisy machine)")
    p.add_argument("--match", choices=sorted(MATCHES),
                   help="a peer's default model and batch (sets --sizes, --batch, --length and overrides)")
    p.add_argument("--threads", type=int, default=0, help="torch threads in each child (0 = torch's default)")
    p.add_argument("--set", nargs="*", default=[], dest="overrides", help="config overrides for every variant")
    p.add_argument("--single", action="store_true", help=argparse.SUPPRESS)
    args = p.parse_args()
    if args.match:
        m = MATCHES[args.match]
        args.sizes, args.batch, args.length = m["sizes"], m["batch"], m["length"]
        args.overrides = m["overrides"] + args.overrides
    if args.threads:
        torch.set_num_threads(args.threads)
    if args.single:  # child process: one variant, one JSON line
        print(json.dumps(run_variant(args.methods[0], args.sizes[0], args.precisions[0], args.batch,
                                     args.length, args.warmup, args.repeats, args.device, args.preset,
                                     args.overrides)))
        return
    rounds = []
    for _ in range(args.rounds):
        results = []
        for method in args.methods:
            for size in args.sizes:
                for prec in args.precisions:
                    cmd = [sys.executable, __file__, "--single", "--methods", method, "--sizes", size,
                           "--precisions", prec, "--batch", str(args.batch), "--length", str(args.length),
                           "--warmup", str(args.warmup), "--repeats", str(args.repeats),
                           "--device", args.device, "--preset", args.preset,
                           "--threads", str(args.threads), "--set", *args.overrides]
                    proc = subprocess.run(cmd, capture_output=True, text=True)
                    if proc.returncode:
                        results.append({"method": method, "size": size, "precision": prec,
                                        "error": proc.stderr.strip().splitlines()[-1:]})
                    else:
                        results.append(json.loads(proc.stdout.strip().splitlines()[-1]))
        rounds.append((results, _ratios(results)))
    ratios = {k: [r[k] for _, r in rounds if k in r] for k in rounds[0][1]}
    summary = {k: {"median": statistics.median(v), "min": min(v), "max": max(v)} for k, v in ratios.items()}
    checks = {}
    for k, v in summary.items():
        if "_time_dreamsac_over_dreamerv3" in k:
            checks[k] = {"value": v["median"], "target_max": TARGETS["time_ratio"], "met": v["median"] <= TARGETS["time_ratio"]}
        if "_memory_dreamsac_over_dreamerv3" in k:
            checks[k] = {"value": v["median"], "target_max": TARGETS["memory_ratio"], "met": v["median"] <= TARGETS["memory_ratio"]}
    for r in rounds[-1][0]:
        if "share_of_dense_matmul" in r:
            checks[f"{r['method']}_{r['size']}_{r['precision']}_flops_share"] = {
                "value": r["share_of_dense_matmul"], "target_min": TARGETS["flops_share"],
                "met": r["share_of_dense_matmul"] >= TARGETS["flops_share"]}
    checks.update(absolute_checks(rounds[-1][0]))
    print(json.dumps({"benchmark": "update", "match": args.match, "overrides": args.overrides,
                      "device": args.device, "torch": torch.__version__,
                      "threads": torch.get_num_threads(), "cpu": platform.processor() or platform.machine(),
                      "paper": {"time_ratio": 1.35, "memory_ratio": 1.12}, "targets": TARGETS,
                      "results": [r for res, _ in rounds for r in res], "ratios": summary,
                      "checks": checks}, indent=2))


def _ratios(results: list[dict]) -> dict:
    med = {(r["method"], r["size"], r["precision"]): r for r in results if "error" not in r}
    ratios = {}
    for (method, size, prec), r in med.items():
        bases = ["dreamerv3"] if method != "dreamerv3" else []
        if "@" in method:  # a variant against its plain method, e.g. the cost of L_vr
            bases.append(method.partition("@")[0])
        for base_name in bases:
            if (base_name, size, prec) in med:
                base = med[(base_name, size, prec)]
                ratios[f"{size}_{prec}_time_{method}_over_{base_name}"] = r["sec_per_update_median"] / base["sec_per_update_median"]
                ratios[f"{size}_{prec}_memory_{method}_over_{base_name}"] = r["peak_memory_MB"] / base["peak_memory_MB"]
        if prec == "bfloat16" and (method, size, "float32") in med:
            ratios[f"{method}_{size}_time_bf16_over_fp32"] = r["sec_per_update_median"] / med[(method, size, "float32")]["sec_per_update_median"]
    return ratios


# issue 16's targets (docs/performance.md): ratios DreamSAC / DreamerV3; absolute times and peak
# memory of DreamerV3 at the dreamerv3-torch size and of DreamSAC at the paper preset (50 x 64)
TARGETS = {"time_ratio": 1.6, "memory_ratio": 1.3, "flops_share": 0.30,
           "dv3torch_sec": 4.0, "dv3torch_MB": 3072, "paper_dreamsac_sec": 15.0, "paper_dreamsac_MB": 5120}


def absolute_checks(results: list[dict]) -> dict:
    """Seconds per update and peak memory against the absolute targets, per variant measured."""
    checks = {}
    for r in results:
        if "error" in r:
            continue
        key = f"{r['method']}_{r['size']}_{r['precision']}_{r['batch'][0]}x{r['batch'][1]}"
        if r["method"] == "dreamerv3" and r["size"] == "dv3torch":
            sec, mb = TARGETS["dv3torch_sec"], TARGETS["dv3torch_MB"]
        elif r["method"] == "dreamsac" and r["size"] == "12m" and r["batch"] == [50, 64]:
            sec, mb = TARGETS["paper_dreamsac_sec"], TARGETS["paper_dreamsac_MB"]
        else:
            continue
        checks[key + "_sec"] = {"value": r["sec_per_update_median"], "target_max": sec,
                                "met": r["sec_per_update_median"] <= sec}
        checks[key + "_MB"] = {"value": r["peak_memory_MB"], "target_max": mb, "met": r["peak_memory_MB"] <= mb}
    return checks


if __name__ == "__main__":
    main()
