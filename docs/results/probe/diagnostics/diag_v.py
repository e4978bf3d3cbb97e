"""How much does V(q) act? (results/README.md 7g; a one-off diagnostic, not part of the package)

    python docs/results/probe/diagnostics/diag_v.py RUN DATA

For the posterior states along the last 4 episodes of DATA: |dt dH/dq| (the potential's kick)
against |dt dH/dp| (the drift of q), and along a 50-step open loop from step 10 with the
recorded actions the same terms and |q_t - q_10|, every 10 steps."""
import glob, sys, json
import numpy as np, torch
from dreamsac.runs import load_run
from dreamsac.evaluation.evaluate import episode_posterior
from dreamsac.world_model.integrators import hamiltonian_grads
run = sys.argv[1]
cfg, agent, _ = load_run(run)
wm = agent.wm; dyn = wm.dynamics
files = sorted(glob.glob(sys.argv[2] + '/*.npz'))[-4:]
out = {"run": run, "dt": dyn.dt}
kick, drift, pn, qn, qstd = [], [], [], [], []
with torch.no_grad():
    for f in files:
        d = dict(np.load(f))
        ep = {k: d[k] for k in ("image", "reward", "is_terminal", "is_last")}
        ep["action"] = d["action"][1:]
        post = episode_posterior(wm, ep)
        z = post["mean"].float()
        q, p = z.split(dyn.half, -1)
        dq, dp = hamiltonian_grads(dyn.hamiltonian, q, p)
        kick.append((dyn.dt * dq).norm(dim=-1).mean().item()); drift.append((dyn.dt * dp).norm(dim=-1).mean().item())
        pn.append(p.norm(dim=-1).mean().item()); qn.append(q.norm(dim=-1).mean().item())
        qstd.append(q.std(0).norm(dim=-1).mean().item())
        # open loop from step 10 with the recorded actions
        state = {k: v[10:11] for k, v in dyn.mode(post).items()}
        acts = torch.as_tensor(ep["action"][10:60])
        qs = []
        for t in range(50):
            state = dyn.img_step(state, acts[t:t+1], mode=True)
            qs.append(state["mean"])
        zz = torch.cat(qs).float(); qq, pp = zz.split(dyn.half, -1)
        dq2, dp2 = hamiltonian_grads(dyn.hamiltonian, qq, pp)
        out.setdefault("rollout", []).append({"kick_t": (dyn.dt * dq2).norm(dim=-1).mean(-1)[::10].tolist(),
                                              "drift_t": (dyn.dt * dp2).norm(dim=-1).mean(-1)[::10].tolist(),
                                              "q_dist_from_start": (qq - z[10:11].split(dyn.half, -1)[0]).norm(dim=-1).mean(-1)[::10].tolist()})
out.update(kick=np.mean(kick), drift=np.mean(drift), p_norm=np.mean(pn), q_norm=np.mean(qn), q_std_over_episode=np.mean(qstd))
print(json.dumps(out, indent=1))
