"""The world-model loss and its backward at the tiny preset (16 x 64, the posterior filter's 64
Euler steps differentiate H twice), with H's activation nets.SecondOrderSiLU against torch's
nn.SiLU, alternated in one process. Run from the repository root:
    python docs/results/perf/world_model_silu_ab_session11.py THREADS ROUNDS
Prints the median s and (min-max) per variant over the rounds after the first, and their ratio."""
import statistics, sys, time
import numpy as np, torch
sys.path.insert(0, "benchmarks")
from bench_update import synthetic_batch
from dreamsac.agent import Agent
from dreamsac.config import load_config
from dreamsac.nets import SecondOrderSiLU
torch.set_num_threads(int(sys.argv[1]) if len(sys.argv) > 1 else 1)
rounds = int(sys.argv[2]) if len(sys.argv) > 2 else 4
cfg = load_config(["tiny"], ["method=dreamsac", "replay.batch=16", "replay.length=64"])
torch.manual_seed(0)
agent = Agent({"image": (64, 64, 3)}, 6, cfg, "cpu")
data = agent.to_torch(synthetic_batch(16, 64, 6, np.random.default_rng(0)))
params = [p for p in agent.wm.parameters() if p.requires_grad]


def set_act(kind):
    for mod in agent.wm.dynamics.hamiltonian.modules():
        for name, child in mod.named_children():
            if isinstance(child, (SecondOrderSiLU, torch.nn.SiLU)):
                setattr(mod, name, SecondOrderSiLU() if kind == "second_order" else torch.nn.SiLU())


times = {}
for rnd in range(rounds):
    for act in (("second_order", "torch") if rnd % 2 == 0 else ("torch", "second_order")):
        set_act(act)
        torch.manual_seed(1)
        t = time.perf_counter()
        loss, _, _ = agent.wm.loss(data)
        torch.autograd.backward(loss, inputs=params)
        times.setdefault(act, []).append(time.perf_counter() - t)
med = {k: statistics.median(v[1:]) for k, v in times.items()}
for k, v in times.items():
    print(k, "median %.3f s (%.3f-%.3f)" % (med[k], min(v[1:]), max(v[1:])), [round(x, 3) for x in v])
ratios = [a / b for a, b in zip(times["second_order"][1:], times["torch"][1:])]
print("second_order / torch per round", [round(r, 3) for r in ratios], "median %.3f" % statistics.median(ratios))
