"""Say on screen, from a run's eval/metrics.json, whether its world model predicts: the open
loop's probe position error at H = 16 after the context frames against holding the last frame
(copy) and the mean position, VPT against copy and the mean frame, and, with a learned H,
Pearson(H_phi, true E). Prints what was measured, then one verdict line; where the demo's model
does not predict, it also shows the closest DreamSAC variant that does on the images (a run
committed under docs/results, too long for a demo), read from that run's own metrics.json.
Exits 0 either way.

    python scripts/demo_verdict.py runs/demo-20261222-0700
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import yaml

ROOT = Path(__file__).resolve().parents[1]
# The closest DreamSAC variant (docs/results/notebook/07v-system-identification.md): the sysid
# objective with a separable H at 9,000 updates on the zero-action pendulum, about an hour here.
CLOSEST = ROOT / "docs" / "results" / "probe" / "sysid_calibration" / "sep9000_s1"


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


def closest(folder: Path = CLOSEST, horizon: str = "30") -> list[str]:
    """Lines showing the committed run in `folder`: its open loop's per-pixel MSE at `horizon`
    against copy and the mean frame, the share of frames where the body is lost, and its strip."""
    path = folder / "metrics.json"
    if not path.exists():
        return [f"  (the closest variant's scores are not here: {path} is missing)"]
    m = json.loads(path.read_text())
    pc = m.get("prediction_context") or m["prediction"]
    refs = pc["references"]
    policy = (m.get("options") or m.get("vpt") or {}).get("policy", "random")   # what acted in its test episodes
    strip = folder / "context_prediction.png"
    cfg = yaml.safe_load((folder / "config.yaml").read_text()) if (folder / "config.yaml").exists() else {}
    variants = ((cfg or {}).get("research") or {}).get("variants") or []
    return [f"  closest DreamSAC variant (committed, not run by the demo): {m['method']} "
            f"with research.variants={variants}, {m['counters'].get('updates', '?')} updates:",
            f"    per-pixel MSE at H = {horizon}: {pc['horizons'][horizon]:.2e} (copy {refs['copy']['mse'][horizon]:.2e}, "
            f"mean frame {refs['mean_frame']['mse'][horizon]:.2e}); body lost in "
            f"{pc['position_lost']['16']:.0%} of the frames at H = 16 ({policy}-action test episodes)",
            f"    its strip: {strip.relative_to(ROOT) if strip.exists() else '(missing)'}; how it was run: "
            "docs/results/notebook/07v-system-identification.md"]


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("run", type=Path, help="run directory with eval/metrics.json (from dreamsac evaluate)")
    parser.add_argument("--horizon", default="16", help="open-loop step to judge at (default 16)")
    args = parser.parse_args(argv)
    path = args.run / "eval" / "metrics.json"
    if not path.exists():
        print(f"demo_verdict: no {path}; run `dreamsac evaluate {args.run}` first", file=sys.stderr)
        return 2
    lines = verdict(json.loads(path.read_text()), args.horizon)
    if "NOT" in lines[-1]:
        lines += closest()
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
