"""Environment collection throughput (random actions) for dreamsac.envs.

For each env and shadows setting, measures agent steps per second summed over
envs for three layouts: ``inproc`` (1 env, SyncVectorEnv in this process),
``async1`` (1 spawned worker) and ``async2`` (2 spawned workers). Each layout
runs ``--repeats`` timed segments of ``--steps`` vector steps after a warm-up;
startup (construct + first reset) is timed separately. ``loadavg_*`` show other
load on the machine, which skews the parallel numbers. Prints JSON to stdout, with the target
of 2 workers >= 1.7x one worker under "check_2_workers". Probe envs render with numpy (no
shadows setting).

    python benchmarks/bench_collect.py [--steps 100] [--repeats 3]
"""

import argparse
import json
import os
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from dreamsac.envs import ensure_gl, make_vector_env  # noqa: E402

LAYOUTS = {"inproc": (1, False), "async1": (1, True), "async2": (2, True)}
TARGET_SPEEDUP = 1.7  # issue 9: 2 workers >= 1.7x one worker


def measure(name, shadows, num_envs, parallel, steps, repeats, warmup=5):
    start = time.perf_counter()
    venv = make_vector_env(name, num_envs, seed=0, parallel=parallel, shadows=shadows)
    venv.action_space.seed(0)
    venv.reset()
    startup = time.perf_counter() - start
    try:
        for _ in range(warmup):
            venv.step(venv.action_space.sample())
        rates, cpu = [], 0.0
        for _ in range(repeats):
            actions = [venv.action_space.sample() for _ in range(steps)]  # (N, A) each
            start, cpu_start = time.perf_counter(), time.process_time()
            for action in actions:
                venv.step(action)
            rates.append(steps * num_envs / (time.perf_counter() - start))
            cpu += time.process_time() - cpu_start
    finally:
        venv.close()
    # CPU time of this process per env step: the whole cost when in-process, and
    # unaffected by other load on the machine (unlike steps_per_s).
    return {"startup_s": round(startup, 2),
            "main_cpu_ms_per_step": round(1000 * cpu / (steps * num_envs * repeats), 2),
            "steps_per_s": {"median": round(statistics.median(rates), 1),
                            "min": round(min(rates), 1), "max": round(max(rates), 1),
                            "runs": [round(r, 1) for r in rates]}}


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=100, help="vector steps per timed run")
    parser.add_argument("--repeats", type=int, default=3, help="timed runs per layout")
    parser.add_argument("--envs", nargs="+", default=["dmc:walker_walk", "fetch:reach", "probe:pendulum"])
    args = parser.parse_args()

    report = {"gl_backend": ensure_gl(), "cpus": os.cpu_count(), "steps": args.steps,
              "repeats": args.repeats, "unit": "agent steps per second, summed over envs",
              "loadavg_before": [round(x, 2) for x in os.getloadavg()], "results": []}
    for name in args.envs:
        for shadows in ((True, False) if not name.startswith("probe:") else (False,)):  # probes: no lights
            row = {"env": name, "shadows": shadows}
            for layout, (num_envs, parallel) in LAYOUTS.items():
                print(f"{name} shadows={shadows} {layout} ...", file=sys.stderr, flush=True)
                row[layout] = measure(name, shadows, num_envs, parallel, args.steps, args.repeats)
            median = {k: row[k]["steps_per_s"]["median"] for k in LAYOUTS}
            row["ratio_async2_vs_async1"] = round(median["async2"] / median["async1"], 2)
            row["ratio_async2_vs_inproc"] = round(median["async2"] / median["inproc"], 2)
            row["check_2_workers"] = {"value": row["ratio_async2_vs_async1"], "target_min": TARGET_SPEEDUP,
                                      "met": row["ratio_async2_vs_async1"] >= TARGET_SPEEDUP}
            report["results"].append(row)
    report["loadavg_after"] = [round(x, 2) for x in os.getloadavg()]  # >0 means other load
    print(json.dumps(report, indent=2))


if __name__ == "__main__":
    main()
