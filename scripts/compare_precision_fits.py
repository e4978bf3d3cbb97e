"""bf16 against fp32 training: world-model losses of `dreamsac fit` runs side by side.

    for s in 0 1; do for p in bfloat16 float32; do
      dreamsac fit --data DATA --logdir ROOT/${p}_s$s --preset probe --method dreamerv3 \\
          --env probe:pendulum --seed $s --set precision=$p train.steps=300 train.log_every=25
    done; done
    python scripts/compare_precision_fits.py ROOT

Prints, at every logged update, wm/loss and wm/image_loss of each run, the mean |bf16 - fp32|
over seeds and the mean |seed 0 - seed 1| over precisions (the seed noise it is compared to).
(docs/performance.md, "bf16 on this CPU".)
"""

from __future__ import annotations

import argparse
import json
import statistics
from pathlib import Path

PRECISIONS, SEEDS = ("bfloat16", "float32"), (0, 1)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("root", type=Path, help="folder holding bfloat16_s0, bfloat16_s1, float32_s0, float32_s1")
    args = p.parse_args()
    rows = {}
    for prec in PRECISIONS:
        for s in SEEDS:
            path = args.root / f"{prec}_s{s}" / "metrics.jsonl"
            if not path.exists():
                raise SystemExit(f"{path} is missing: run the four fits of this script's docstring first")
            rows[(prec, s)] = {d["step"]: d for d in map(json.loads, path.read_text().splitlines())}
    steps = sorted(set.intersection(*(set(r) for r in rows.values())))
    print("update " + " ".join(f"{p[:4]}_s{s:<3}" for p, s in rows) + "  |bf16-fp32|  |s0-s1|")
    for key in ("wm/loss", "wm/image_loss"):
        print(key)
        for st in steps:
            v = {k: r[st][key] for k, r in rows.items()}
            prec_gap = statistics.mean(abs(v[("bfloat16", s)] - v[("float32", s)]) for s in SEEDS)
            seed_gap = statistics.mean(abs(v[(p, 0)] - v[(p, 1)]) for p in PRECISIONS)
            print(f"{st:6d} " + " ".join(f"{x:9.2f}" for x in v.values()) + f"  {prec_gap:10.2f}  {seed_gap:7.2f}")


if __name__ == "__main__":
    main()
