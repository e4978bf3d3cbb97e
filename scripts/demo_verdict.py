"""Say on screen, from a run's eval/metrics.json, whether its world model predicts: the open
loop's probe position error at H = 16 after the context frames against holding the last frame
(copy) and the mean position, VPT against copy and the mean frame, and, with a learned H,
Pearson(H_phi, true E). Prints what was measured, then one verdict line; exits 0 either way.

    python scripts/demo_verdict.py runs/demo-20261222-0700
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path


def verdict(m: dict, horizon: str = "16") -> list[str]:
    pc = m.get("prediction_context") or m["prediction"]
    err, refs = pc["position_error"].get(horizon), pc["references"]
    copy = refs["copy"]["position_error"].get(horizon)
    mean = (refs.get("mean_position") or refs.get("mean") or {}).get("position_error", {}).get(horizon)
    lines = [f"{m['method']} on {m['env']}, {m['counters'].get('updates', '?')} updates:",
             f"  position error at H = {horizon}: model {err:.3f}, copy {copy:.3f}"
             + (f", mean position {mean:.3f}" if mean is not None else "")]
    vpt = m.get("vpt")
    if vpt:
        r = vpt["references"]
        lines.append(f"  VPT (median of {len(vpt['model']['per_sequence'])}, cap {vpt['cap']}): model "
                     f"{vpt['model']['median']:g}, copy {r['copy']['median']:g}, mean frame {r['mean_frame']['median']:g}")
    if "probe" in m and m["probe"].get("pearson") is not None:
        lines.append(f"  Pearson(H_phi, true energy): {m['probe']['pearson']:.2f}")
    beats = err is not None and copy is not None and err < copy and (mean is None or err < mean)
    lines.append("  verdict: it PREDICTS the motion (beats copy and the mean at H = %s)" % horizon if beats else
                 "  verdict: it does NOT predict yet: its open loop is no better than holding the last frame "
                 "(docs/results/README.md has what does)")
    return lines


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("run", type=Path, help="run directory with eval/metrics.json (from dreamsac evaluate)")
    parser.add_argument("--horizon", default="16", help="open-loop step to judge at (default 16)")
    args = parser.parse_args(argv)
    path = args.run / "eval" / "metrics.json"
    if not path.exists():
        print(f"demo_verdict: no {path}; run `dreamsac evaluate {args.run}` first", file=sys.stderr)
        return 2
    print("\n".join(verdict(json.loads(path.read_text()), args.horizon)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
