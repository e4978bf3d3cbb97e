"""|dt g(q) a| (the action's kick) against |dt dH/dq| and the observed |p_t - p_{t-1}|, on 8 fresh episodes."""
import sys, torch
from dreamsac.runs import load_run
from dreamsac.envs import make_env, env_kwargs
from dreamsac.evaluation.evaluate import EvalOptions, collect, episode_posterior
from dreamsac.world_model.integrators import control_force
from dreamsac.world_model.hssm import bound_action
torch.set_num_threads(1)
for run in sys.argv[1:]:
    cfg, agent, _ = load_run(run)
    env = make_env(cfg.env.name, seed=0, **env_kwargs(cfg))
    eps = collect(env, agent, EvalOptions(episodes=8, seed=0))
    dyn = agent.wm.dynamics
    rows = []
    with torch.no_grad():
        for ep in eps:
            post = episode_posterior(agent.wm, ep)
            z = post["mean"].float()
            q, p = z[:-1].split(dyn.half, -1)
            a = bound_action(torch.as_tensor(ep["action"][:len(ep["image"]) - 1]).float())   # a_t: frame t -> t+1
            force = control_force(dyn.input_matrix, q, a)                                  # (T-1, N, D)
            kick = -dyn.vector_field(z[:-1])[..., dyn.half:]                               # dH/dq
            dp = z[1:, :, dyn.half:] - p
            rows.append(torch.stack([dyn.dt * force, dyn.dt * kick, dp]).norm(dim=-1).mean(-1))
    g, k, d = torch.cat(rows, 1).mean(1).tolist()
    print(run, f"|dt g a| {g:.4f}  |dt dH/dq| {k:.4f}  |dp| {d:.4f}  g share {g / d:.3f}")
