"""Same seed, same metrics: run the paper's world model and every research variant for a few
tiny updates and write every logged metric and a digest of the weights, so that two trees (before
and after a refactor) can be compared exactly.

    python scripts/variant_equivalence.py --out old.json      # in the old tree
    python scripts/variant_equivalence.py --out new.json --compare old.json

Each case is given in the pre-refactor flat keys (`dreamsac.momentum=velocity`, ...); a tree that
renamed them reads them through `config.upgrade_legacy`, as it reads an old run's config.yaml.
"""

from __future__ import annotations

import argparse
import hashlib
import json

import numpy as np
import torch

CASES = {
    "paper": {},
    "w/o H_phi (mlp H)": {"dreamsac.hamiltonian": "mlp"},
    "separable": {"dreamsac.separable": True},
    "quadratic kinetic": {"dreamsac.kinetic": "quadratic"},
    "residual kinetic": {"dreamsac.kinetic": "residual"},
    "metric kinetic": {"dreamsac.kinetic": "metric", "dreamsac.metric_bound": 0.3},
    "mlp H quadratic": {"dreamsac.hamiltonian": "mlp", "dreamsac.kinetic": "quadratic"},
    "velocity": {"dreamsac.kinetic": "quadratic", "dreamsac.momentum": "velocity",
                 "dreamsac.train_integrator": "symplectic_euler", "dreamsac.imag_integrator": "symplectic_euler"},
    "black box": {"dreamsac.dynamics": "mlp"},
    "black box velocity": {"dreamsac.dynamics": "mlp", "dreamsac.momentum": "velocity", "dreamsac.kinetic": "quadratic",
                           "dreamsac.train_integrator": "symplectic_euler",
                           "dreamsac.imag_integrator": "symplectic_euler"},
    "mean start": {"dreamsac.prior_from": "mean"},
    "first prior step": {"dreamsac.first_prior": "step"},
    "prior noise": {"dreamsac.prior_noise": 0.1},
    "prior noise across": {"dreamsac.prior_noise": 0.1, "dreamsac.prior_noise_dirs": "across",
                           "dreamsac.kinetic": "quadratic"},
    "hill": {"dreamsac.kinetic": "quadratic", "model.loss_scales.hill": 1.0, "dreamsac.hill_margin": 0.01},
    "overshoot": {"model.overshoot": 4, "model.overshoot_starts": 2},
    "latent overshoot": {"model.latent_overshoot": 4, "model.overshoot_starts": 0},
    "slot decoder": {"dreamsac.decoder_input": "slots"},
    "group lrs": {"dreamsac.prior_std_lr": 1e-3, "dreamsac.dynamics_lr": 2e-3},
    "staged": {"dreamsac.dynamics": "mlp", "dreamsac.dt": 1.0, "dreamsac.encoder": "cnn",
               "dreamsac.kinetic": "quadratic", "dreamsac.momentum": "velocity",
               "dreamsac.train_integrator": "symplectic_euler", "dreamsac.imag_integrator": "symplectic_euler",
               "dreamsac.prior_from": "mean", "dreamsac.prior_init_std": 0.1, "dreamsac.decoder_input": "slots",
               "model.latent_overshoot": 4, "model.overshoot_starts": 0, "model.loss_scales.latent_overshoot": 1.0,
               "model.overshoot": 4, "model.loss_scales.overshoot": 1.0},
    "staged lie H": {"dreamsac.dt": 1.0, "dreamsac.encoder": "cnn",
                     "dreamsac.kinetic": "quadratic", "dreamsac.momentum": "velocity",
                     "dreamsac.train_integrator": "symplectic_euler", "dreamsac.imag_integrator": "symplectic_euler",
                     "dreamsac.prior_from": "mean", "dreamsac.prior_init_std": 0.1,
                     "dreamsac.decoder_input": "slots", "model.latent_overshoot": 3},
    "dreamerv3": {"method": "dreamerv3"},
    "dreamerv3 latent overshoot": {"method": "dreamerv3", "model.latent_overshoot": 4, "model.overshoot": 2},
}


def nest(flat: dict) -> dict:
    tree: dict = {}
    for key, value in flat.items():
        node = tree
        *parents, last = key.split(".")
        for part in parents:
            node = node.setdefault(part, {})
        node[last] = value
    return tree


def batch(rng: np.random.Generator, B: int = 4, T: int = 16, A: int = 2) -> dict:
    first = np.zeros((B, T), bool)
    first[:, 0] = True
    first[1, 9] = True
    return {"image": rng.integers(0, 256, (B, T, 64, 64, 3), dtype=np.uint8),
            "action": rng.uniform(-1, 1, (B, T, A)).astype(np.float32),
            "reward": rng.normal(size=(B, T)).astype(np.float32),
            "is_first": first, "is_terminal": np.zeros((B, T), bool)}


def run(flat: dict, updates: int = 2) -> dict:
    from dreamsac import config
    from dreamsac.agent import Agent
    tree = nest({"method": "dreamsac", **flat})
    if hasattr(config, "upgrade_legacy"):
        tree = config.upgrade_legacy(tree)
    base = config.load_config(["tiny"]).to_dict()
    cfg = config.Config(config.merge(base, tree))
    torch.manual_seed(0)
    agent = Agent({"image": (64, 64, 3)}, 2, cfg)
    rng = np.random.default_rng(0)
    out = {}
    for i in range(updates):
        metrics = agent.train_step(batch(rng))
        out.update({f"{i}/{k}": float(v) for k, v in metrics.items()})
    digest = hashlib.sha256()
    for name, tensor in sorted(agent.state_dict().items()):
        digest.update(name.encode())
        digest.update(tensor.detach().float().cpu().numpy().tobytes())
    out["weights_sha256"] = digest.hexdigest()
    out["wm_opt_lrs"] = [g["lr"] for g in agent.wm_opt.param_groups]
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", required=True, help="JSON file to write")
    parser.add_argument("--compare", help="JSON file of another tree to compare with")
    parser.add_argument("--cases", nargs="*", help="only these cases (default: all)")
    args = parser.parse_args()
    torch.set_num_threads(1)
    results = {name: run(flat) for name, flat in CASES.items() if not args.cases or name in args.cases}
    with open(args.out, "w") as f:
        json.dump(results, f, indent=1, sort_keys=True)
    if args.compare:
        with open(args.compare) as f:
            old = json.load(f)
        bad = 0
        for name, new in results.items():
            ref = old.get(name)
            diff = sorted(k for k in set(ref) | set(new) if ref.get(k) != new.get(k)) if ref else ["missing"]
            print(f"{'same' if not diff else 'DIFFERENT'}  {name}  ({len(new)} values)" + (f": {diff[:6]}" if diff else ""))
            bad += bool(diff)
        raise SystemExit(1 if bad else 0)


if __name__ == "__main__":
    main()
