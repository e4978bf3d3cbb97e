"""Imagination + actor-critic backward at the tiny preset (16 x 64 starts = 1024, horizon 15), one
thread, four variants alternated in one process: H's activation SecondOrderSiLU vs nn.SiLU, and
H/g frozen (optim.frozen) or not. Prints the median s and (min-max) per variant, and peak saved MB."""
import contextlib, statistics, sys, time
import numpy as np, torch
sys.path.insert(0, "benchmarks")  # run from the repository root: python docs/results/perf/imagination_ab_session11.py THREADS ROUNDS
from bench_update import synthetic_batch
import dreamsac.behavior as behavior
from dreamsac.agent import Agent
from dreamsac.config import load_config
from dreamsac.nets import SecondOrderSiLU
from dreamsac.optim import frozen
torch.set_num_threads(int(sys.argv[1]) if len(sys.argv) > 1 else 1)
cfg = load_config(["tiny"], ["method=dreamsac", "replay.batch=16", "replay.length=64"])
torch.manual_seed(0)
agent = Agent({"image": (64, 64, 3)}, 6, cfg, "cpu")
data = agent.to_torch(synthetic_batch(16, 64, 6, np.random.default_rng(0)))
_, post, _ = agent.wm.loss(data)
start = {k: v.detach().reshape(-1, *v.shape[2:]) for k, v in post.items()}
cont = torch.ones(1024)
acts = [m for m in agent.wm.dynamics.hamiltonian.modules()]
def set_act(kind):
    for mod in agent.wm.dynamics.hamiltonian.modules():
        for name, child in mod.named_children():
            if isinstance(child, (SecondOrderSiLU, torch.nn.SiLU)):
                setattr(mod, name, SecondOrderSiLU() if kind == "second_order" else torch.nn.SiLU())
params = [*agent.ac.actor.parameters(), *agent.ac.critic.parameters()]
times = {}
for rnd in range(int(sys.argv[2]) if len(sys.argv) > 2 else 4):
    variants = [(a, f) for a in ("second_order", "torch") for f in (True, False)]
    if rnd % 2: variants.reverse()
    for act, frz in variants:
        set_act(act)
        behavior.frozen = frozen if frz else (lambda *m: contextlib.nullcontext())
        t = time.perf_counter()
        a, c, _ = agent.ac.loss(agent.wm, start, cont)
        torch.autograd.backward(a + c, inputs=params)
        times.setdefault((act, frz), []).append(time.perf_counter() - t)
for k, v in times.items():
    print(k, "median %.2f s (%.2f-%.2f)" % (statistics.median(v[1:]), min(v[1:]), max(v[1:])), [round(x, 2) for x in v])
