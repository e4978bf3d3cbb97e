"""Seconds per training update (world model + actor-critic) on synthetic replay batches.

    python benchmarks/bench_update.py --sizes tiny 12m --batch 16 --length 64 --repeats 5

Prints one JSON object: per size and precision, the median, min and max seconds per update
over `--repeats` timed updates (after `--warmup` untimed ones), trainable parameters, and the
bf16/fp32 ratio measured in the same run. Nothing is asserted: this is a measurement.
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import time

import numpy as np
import torch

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


def time_updates(size: str, precision: str, B: int, T: int, warmup: int, repeats: int, device: str) -> dict:
    cfg = load_config([], [f"model.size={size}", f"precision={precision}", f"device={device}",
                           f"replay.batch={B}", f"replay.length={T}"])
    agent = Agent({"image": (64, 64, 3)}, 6, cfg, device)
    batch = synthetic_batch(B, T, 6, np.random.default_rng(0))
    times = []
    for i in range(warmup + repeats):
        if device.startswith("cuda"):
            torch.cuda.synchronize()
        start = time.perf_counter()
        agent.train_step(batch)  # returns python floats: includes the device sync
        if i >= warmup:
            times.append(time.perf_counter() - start)
    return {"size": size, "precision": precision, "batch": [B, T],
            "params_M": round(sum(p.numel() for p in agent.parameters() if p.requires_grad) / 1e6, 2),
            "sec_per_update_median": statistics.median(times), "sec_per_update_min": min(times),
            "sec_per_update_max": max(times), "repeats": repeats}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--sizes", nargs="+", default=["tiny", "12m"])
    p.add_argument("--precisions", nargs="+", default=["float32", "bfloat16"])
    p.add_argument("--batch", type=int, default=16)
    p.add_argument("--length", type=int, default=64)
    p.add_argument("--warmup", type=int, default=2)
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    args = p.parse_args()
    results = []
    for size in args.sizes:
        for prec in args.precisions:
            results.append(time_updates(size, prec, args.batch, args.length, args.warmup, args.repeats, args.device))
    ratios = {}
    for size in args.sizes:
        by = {r["precision"]: r["sec_per_update_median"] for r in results if r["size"] == size}
        if "float32" in by and "bfloat16" in by:
            ratios[f"{size}_bf16_over_fp32"] = by["bfloat16"] / by["float32"]
    print(json.dumps({"benchmark": "update", "device": args.device, "torch": torch.__version__,
                      "threads": torch.get_num_threads(), "cpu": platform.processor() or platform.machine(),
                      "results": results, "ratios": ratios}, indent=2))


if __name__ == "__main__":
    main()
