import copy

import numpy as np
import pytest
import torch

from dreamsac.agent import Agent
from dreamsac.config import load_config


def batch(B=4, T=16, A=2, seed=0):
    rng = np.random.default_rng(seed)
    # a smooth, learnable video: a bright square moving right, one position per step
    image = np.zeros((B, T, 64, 64, 3), np.uint8)
    for b in range(B):
        for t in range(T):
            x = (4 * t + 8 * b) % 56
            image[b, t, 20:28, x:x + 8] = 255
    data = {"image": image, "action": rng.uniform(-1, 1, (B, T, A)).astype(np.float32),
            "reward": np.ones((B, T), np.float32), "is_first": np.zeros((B, T), bool),
            "is_terminal": np.zeros((B, T), bool)}
    data["is_first"][:, 0] = True
    return data


def make(overrides=()):
    torch.manual_seed(0)
    return Agent({"image": (64, 64, 3)}, 2, load_config(["tiny"], list(overrides)))


@pytest.mark.slow
def test_world_model_fits_a_fixed_batch():
    agent, data = make(["model.lr=1e-3"]), batch()
    first = agent.train_step(data)
    for _ in range(40):
        last = agent.train_step(data)
    assert last["wm/image_loss"] < 0.5 * first["wm/image_loss"]
    assert last["wm/reward_loss"] < first["wm/reward_loss"]
    with torch.no_grad():
        feat = agent.wm.dynamics.feat(agent.wm.dynamics.initial(1))
        assert abs(agent.wm.reward(feat).mean().item() - 1.0) < abs(0.0 - 1.0)  # moved toward r=1


def test_heads_start_at_zero_and_all_parts_get_gradients():
    agent, data = make(), batch()
    with torch.no_grad():
        feat = agent.wm.dynamics.feat(agent.wm.dynamics.initial(3))
        assert agent.wm.reward(feat).mean().abs().max() < 1e-5
        assert agent.ac.critic(feat).mean().abs().max() < 1e-5
    before = {k: v.clone() for k, v in agent.state_dict().items()}
    agent.train_step(data)
    after = agent.state_dict()
    for prefix in ("wm.encoder", "wm.dynamics.gru", "wm.decoder", "wm.reward_head", "ac.actor", "ac.critic"):
        moved = [k for k in after if k.startswith(prefix) and not torch.equal(before[k], after[k])]
        assert moved, prefix
    slow = [k for k in after if k.startswith("ac.slow_critic")]
    assert any(not torch.equal(before[k], after[k]) for k in slow)   # EMA moved ...
    for k in slow:                                                    # ... but only 2% of the way
        fast = k.replace("slow_critic", "critic")
        assert torch.allclose(after[k], before[k] + 0.02 * (after[fast] - before[k]), atol=1e-6)


class _ActionWorld:
    """A toy world model whose imagined state is the last action, feat = (a, 1), and whose reward
    is a known differentiable function of it, r = -(a - 0.5)^2: the best action is 0.5 from
    every state. With `blocked` the state holds the action detached, so the reward's gradient
    cannot reach the action through the model: the backprop ("dynamics") estimator learns
    nothing then, while REINFORCE, which needs no model gradient, still finds the optimum."""

    feat_dim = 2

    def __init__(self, blocked: bool = False):
        self.blocked = blocked
        self.dynamics = self  # the state-space-model calls ActorCritic makes: feat, img_step, fp32_modules

    def feat(self, state):
        return state["x"]

    def fp32_modules(self):
        return ()

    def img_step(self, state, action):
        a = action.detach() if self.blocked else action
        return {"x": torch.cat([a, torch.ones_like(a)], -1)}

    def reward(self, feat):
        return _Mean(-(feat[..., 0] - 0.5) ** 2)

    def cont_logits(self, feat):
        return torch.full(feat.shape[:-1], 10.0)


class _Mean:
    def __init__(self, value):
        self.value = value

    def mean(self):
        return self.value


def _train_on_toy(actor_grad: str, blocked: bool, updates: int = 200) -> tuple[float, float]:
    """ActorCritic.update on `_ActionWorld` under behavior.actor_grad -> the policy's greedy
    action (its mode), averaged over random start states, before and after `updates` updates."""
    from dreamsac.behavior import ActorCritic, resolve_actor_grad

    torch.manual_seed(0)
    cfg = load_config(["tiny"], [f"behavior.actor_grad={actor_grad}", "behavior.actor_lr=1e-3",
                                 "behavior.critic_lr=1e-3", "behavior.horizon=5"])
    m = cfg.model
    ac, wm = ActorCritic(2, 1, cfg.behavior, m.units, m.layers, m.bins), _ActionWorld(blocked)
    assert ac.actor_grad == resolve_actor_grad(cfg.behavior.actor_grad) == actor_grad
    starts = lambda: {"x": torch.cat([torch.rand(256, 1) * 2 - 1, torch.ones(256, 1)], -1)}
    mean_action = lambda: ac.actor(starts()["x"]).mode.mean().item()
    before = mean_action()
    for _ in range(updates):
        ac.update(wm, starts(), torch.ones(256))
    return before, mean_action()


@pytest.mark.slow
def test_backprop_actor_reaches_the_known_best_action_through_the_model_only():
    """behavior.actor_grad=dynamics: the actor's greedy action moves to the reward's optimum, 0.5,
    by the gradient through the imagined states; with that gradient blocked it stays put (so the
    optimum is not reached by a likelihood-ratio gradient instead)."""
    before, after = _train_on_toy("dynamics", blocked=False)
    assert abs(before - 0.5) > 0.3
    assert abs(after - 0.5) < 0.05, (before, after)
    before_blocked, after_blocked = _train_on_toy("dynamics", blocked=True)
    assert abs(after_blocked - before_blocked) < 0.1 and abs(after_blocked - 0.5) > 0.3, (before_blocked, after_blocked)


@pytest.mark.slow
def test_reinforce_actor_reaches_the_known_best_action_without_the_models_gradient():
    """behavior.actor_grad=reinforce: the same optimum with the model's gradient blocked, where
    the backprop estimator cannot move (test above): the score-function gradient alone found it."""
    before, after = _train_on_toy("reinforce", blocked=True)
    assert abs(before - 0.5) > 0.3
    assert abs(after - 0.5) < 0.05, (before, after)


@pytest.mark.parametrize("method", ["dreamerv3", "dreamsac"])
@pytest.mark.parametrize("actor_grad", [None, "auto", "dynamics", "reinforce"])
def test_agent_actor_grad_is_the_configs_resolved_value(method, actor_grad):
    """The agent's actor-critic uses the estimator its config resolves to, whatever
    `behavior.actor_grad`'s default is (None: the default; every action space is continuous)."""
    from dreamsac.behavior import resolve_actor_grad

    agent = make([f"method={method}", *([f"behavior.actor_grad={actor_grad}"] if actor_grad else [])])
    if actor_grad:
        assert agent.cfg.behavior.actor_grad == actor_grad
    assert agent.ac.actor_grad == resolve_actor_grad(agent.cfg.behavior.actor_grad, discrete=False)


def test_actor_grad_auto_resolves_by_action_space():
    from dreamsac.behavior import resolve_actor_grad

    assert resolve_actor_grad("auto", discrete=False) == "dynamics"
    assert resolve_actor_grad("auto", discrete=True) == "reinforce"
    assert resolve_actor_grad("reinforce", discrete=False) == "reinforce"
    with pytest.raises(ValueError, match="actor_grad"):
        resolve_actor_grad("backprop")


def test_rssm_resets_at_is_first_within_a_sequence():
    agent, data = make(), batch(B=1, T=8)
    data["is_first"][0, 5] = True
    d = agent.to_torch(data)
    with torch.no_grad():
        post, _ = agent.wm.dynamics.observe(agent.wm.embed(d), d["action"], d["is_first"])
        tail = {k: v[:, 5:] for k, v in d.items()}
        fresh, _ = agent.wm.dynamics.observe(agent.wm.embed(tail), tail["action"], tail["is_first"])
    # the deterministic state after a reset depends only on the initial state, not the past
    assert torch.allclose(post["deter"][:, 5], fresh["deter"][:, 0], atol=1e-6)
    assert not torch.allclose(post["deter"][:, 4], post["deter"][:, 5])


@pytest.mark.parametrize("precision", ["float32", "bfloat16"])
def test_rssm_filter_with_the_embedding_projected_once_matches_the_concat_layer(precision):
    """RSSM.observe projects the embedding for all T steps at once and slices W_h once; the
    posteriors, and the gradients of embed, post_net and the GRU, must equal the textbook
    post_net(concat(h, e)) filter step by step (and obs_step must agree with observe)."""
    agent, data = make([f"precision={precision}"]), batch(B=2, T=6)
    rssm, d = agent.wm.dynamics, agent.to_torch(data)
    embed = agent.wm.embed(d).detach().requires_grad_(True)

    def textbook():
        state, posts = rssm.initial(2), []
        for t in range(6):
            state, action = rssm.reset(state, d["action"][:, t], d["is_first"][:, t])
            prior = rssm.img_step(state, action)
            logits = rssm._logits(rssm.post_net(torch.cat([prior["deter"], embed[:, t]], -1)))
            state = {"deter": prior["deter"], "logits": logits, "stoch": rssm.sample(logits)}
            posts.append(state)
        return torch.stack([s["logits"] for s in posts], 1), torch.stack([rssm.feat(s) for s in posts], 1)

    def projected():
        post, _ = rssm.observe(embed, d["action"], d["is_first"])
        return post["logits"], rssm.feat(post)

    def stepwise():
        state, logits = rssm.initial(2), []
        for t in range(6):
            state, _ = rssm.obs_step(state, d["action"][:, t], embed[:, t], d["is_first"][:, t])
            logits.append(state["logits"])
        return torch.stack(logits, 1), None

    wrt = [embed, rssm.post_net[0].weight, rssm.gru.linear.weight]
    results = []
    for run in (textbook, projected):
        torch.manual_seed(1)
        with agent.autocast():
            logits, feat = run()
        grads = torch.autograd.grad(feat.float().square().sum() + logits.sum(), wrt)
        results.append((logits.float().detach(), [g.float() for g in grads]))
    torch.manual_seed(1)
    with torch.no_grad(), agent.autocast():
        step_logits = stepwise()[0].float()
    (l1, g1), (l2, g2) = results
    tol = 1e-5 if precision == "float32" else 3e-2
    assert torch.allclose(l1, l2, atol=tol) and torch.allclose(l2, step_logits, atol=tol)
    for a, b in zip(g1, g2):
        assert a.abs().sum() > 0
        assert (a - b).norm() <= tol * a.norm() * (1 if precision == "float32" else 3), ((a - b).norm(), a.norm())


def test_policy_actions_bounded_and_reproducible_under_a_seed():
    agent = make()
    obs = {"image": batch()["image"][:, 0], "is_first": np.ones(4, bool)}
    acts = []
    for explore in (False, False, True):
        torch.manual_seed(1)  # latents are sampled in both modes, as in DreamerV3
        acts.append(agent.policy(obs, agent.initial_policy_state(4), explore=explore)[0])
    assert acts[0].shape == (4, 2) and np.abs(acts[2]).max() <= 1
    np.testing.assert_array_equal(acts[0], acts[1])
    assert not np.array_equal(acts[0], acts[2])      # exploration adds action noise


def test_resume_keeps_fused_adamw_and_its_state():
    """A checkpoint written by an unfused AdamW resumes into the fused one (and back) with the
    same moments: the next steps match those of the optimiser that wrote it."""
    from dreamsac.optim import adamw_factory, load_optimizer_state

    torch.manual_seed(0)
    w0 = torch.randn(5, 3)
    for fused in (False, True):
        w = torch.nn.Parameter(w0.clone())
        opt = torch.optim.AdamW([w], 1e-2, fused=not fused)  # the writer: the other kind
        for _ in range(3):
            w.grad = w.detach() ** 2
            opt.step()
        saved = copy.deepcopy(opt.state_dict())
        w_resumed = torch.nn.Parameter(w.detach().clone())
        resumed = torch.optim.AdamW([w_resumed], 1e-2, fused=fused)
        load_optimizer_state(resumed, saved)
        assert bool(resumed.param_groups[0]["fused"]) is fused
        for p, o in ((w, opt), (w_resumed, resumed)):
            for _ in range(2):
                p.grad = p.detach() ** 2
                o.step()
        torch.testing.assert_close(w_resumed.detach(), w.detach(), rtol=1e-5, atol=1e-6)
    assert adamw_factory(torch.device("cpu"))([torch.nn.Parameter(w0)], 1e-3).param_groups[0]["fused"]


def test_dreamerv3_torch_size_has_that_repositorys_world_model_size():
    """`bench_update.py --match dreamerv3-torch` compares with NM512/dreamerv3-torch's default
    model, whose world model has 15.69M parameters (counted there); the size row must match."""
    import importlib.util
    from pathlib import Path

    spec = importlib.util.spec_from_file_location(
        "bench_update", Path(__file__).parent.parent / "benchmarks" / "bench_update.py")
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    match = bench.MATCHES["dreamerv3-torch"]
    cfg = load_config([], [f"model.size={match['sizes'][0]}", *match["overrides"]])
    agent = Agent({"image": (64, 64, 3)}, 6, cfg)
    params = sum(p.numel() for p in agent.wm.parameters())
    assert abs(params / 1e6 - 15.69) < 0.01, params
    assert (match["batch"], match["length"], agent.ac.actor_grad) == (16, 64, "dynamics")


def test_memory_breakdown_counts_every_phase_of_both_methods():
    """`benchmarks/memory_breakdown.py` runs on today's world models (it broke once unnoticed):
    each phase saves some bytes for backward, DreamSAC's L_vr included, and the imagined
    actor-critic phase is there."""
    import importlib.util
    import sys
    from pathlib import Path

    bench_dir = Path(__file__).parent.parent / "benchmarks"
    sys.path.insert(0, str(bench_dir))
    try:
        spec = importlib.util.spec_from_file_location("memory_breakdown", bench_dir / "memory_breakdown.py")
        bench = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(bench)
        for method, extra in (("dreamerv3", set()), ("dreamsac", {"view_loss"})):
            row = bench.breakdown(method, ["tiny"], ["behavior.horizon=3"], 2, 4)
            phases = {"encoder", "posterior_filter", "decoder_heads_kl", "imagination_actor_critic"} | extra
            assert set(row["saved_MB"]) == phases, row
            assert all(v > 0 for v in row["saved_MB"].values()), row
    finally:
        sys.path.remove(str(bench_dir))
