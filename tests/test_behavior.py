import pytest
import torch

from dreamsac.behavior import ReturnNormalizer, lambda_return


def test_lambda_return_hand_worked():
    # H = 2, one trajectory. gamma = 0.5, lambda = 0.5.
    reward = torch.tensor([[1.0], [2.0]])        # r_1, r_2
    value = torch.tensor([[0.0], [4.0], [8.0]])  # v_0, v_1, v_2
    cont = torch.tensor([[1.0], [1.0]])
    ret = lambda_return(reward, value, cont, discount=0.5, lam=0.5)
    # R_1 = r_2 + g (( 1-l) v_2 + l v_2) = 2 + 0.5 * 8 = 6
    # R_0 = r_1 + g ((1-l) v_1 + l R_1) = 1 + 0.5 * (0.5*4 + 0.5*6) = 3.5
    assert torch.allclose(ret, torch.tensor([[3.5], [6.0]]))


def test_lambda_return_limits_and_termination():
    reward = torch.tensor([[1.0], [1.0], [1.0]])
    value = torch.tensor([[0.0], [10.0], [10.0], [10.0]])
    cont = torch.ones(3, 1)
    mc = lambda_return(reward, value, cont, 1.0, 1.0)       # lambda=1: rewards + bootstrap v_H
    assert torch.allclose(mc[:, 0], torch.tensor([13.0, 12.0, 11.0]))
    td = lambda_return(reward, value, cont, 1.0, 0.0)       # lambda=0: one-step TD
    assert torch.allclose(td[:, 0], torch.tensor([11.0, 11.0, 11.0]))
    cont = torch.tensor([[0.0], [1.0], [1.0]])              # episode ends after r_1
    assert lambda_return(reward, value, cont, 0.9, 0.95)[0, 0] == 1.0


def test_return_normalizer_percentiles_with_ema():
    norm = ReturnNormalizer(decay=0.0, limit=1.0)            # decay 0: just this batch
    ret = torch.arange(101, dtype=torch.float32)             # percentiles 5 and 95 = 5, 95
    norm.update(ret)
    assert torch.isclose(norm.low, torch.tensor(5.0)) and torch.isclose(norm.high, torch.tensor(95.0))
    assert torch.isclose(norm.scale(), torch.tensor(90.0))
    slow = ReturnNormalizer(decay=0.99, limit=1.0)
    slow.update(ret)                                         # EMA from 0: 1% of the way
    assert torch.isclose(slow.high, torch.tensor(0.95)) and torch.isclose(slow.scale(), torch.tensor(1.0))
    for _ in range(2000):
        slow.update(ret)
    assert torch.isclose(slow.scale(), torch.tensor(90.0), rtol=1e-3)
    small = ReturnNormalizer(decay=0.0, limit=1.0)
    small.update(torch.linspace(0, 0.1, 50))                 # narrow returns are not blown up
    assert small.scale() == 1.0


class _Mean:
    def __init__(self, value):
        self.value = value

    def mean(self):
        return self.value


class _ToyDynamics(torch.nn.Module):
    """feat = (last action, a slow trace of it, 1): the reward reads the action directly."""

    feat_dim = 3

    def feat(self, state):
        return state["x"]

    def fp32_modules(self):  # the StateSpaceModel interface: nothing that runs outside autocast
        return ()

    def img_step(self, state, action):
        x = state["x"]
        return {"x": torch.cat([action, 0.9 * x[..., 1:2] + 0.1 * action, torch.ones_like(action)], -1)}


class _ToyWorldModel(torch.nn.Module):
    def __init__(self):
        super().__init__()
        self.dynamics = _ToyDynamics()

    def reward(self, feat):
        return _Mean(-(feat[..., 0] - 0.5) ** 2)      # best action: 0.5

    def cont_logits(self, feat):
        return torch.full(feat.shape[:-1], 10.0)


@pytest.mark.slow
def test_reinforce_actor_learns_a_known_imagined_reward(one_thread):
    """End to end through ActorCritic.loss: REINFORCE with normalised advantages moves the policy
    mean to the reward's optimum and the critic's value toward the return."""
    from dreamsac.behavior import ActorCritic
    from dreamsac.config import load_config

    torch.manual_seed(0)
    cfg = load_config(["tiny"])
    m = cfg.model
    ac, wm = ActorCritic(3, 1, cfg.behavior, m.units, m.layers, m.bins), _ToyWorldModel()
    actor_opt = torch.optim.Adam(ac.actor.parameters(), 1e-3, eps=1e-5)
    critic_opt = torch.optim.Adam(ac.critic.parameters(), 1e-3, eps=1e-5)
    start = {"x": torch.randn(256, 3)}
    before = ac.actor(start["x"]).base_dist.mean.mean().item()
    for _ in range(400):
        start = {"x": torch.randn(256, 3)}
        actor_loss, critic_loss, metrics = ac.loss(wm, start, torch.ones(256))
        actor_opt.zero_grad()
        actor_loss.backward(inputs=list(ac.actor.parameters()))
        actor_opt.step()
        critic_opt.zero_grad()
        critic_loss.backward(inputs=list(ac.critic.parameters()))
        critic_opt.step()
        ac.update_slow_critic()
    dist = ac.actor(start["x"])
    assert abs(before - 0.5) > 0.3
    assert abs(dist.base_dist.mean.mean().item() - 0.5) < 0.1
    assert metrics["ac/value"] < -0.5                  # learned a negative value from zero init


# ----------------------------------------------------------------------------- tanh-Gaussian actor
def test_tanh_normal_density_samples_and_entropy():
    """nets.TanhNormal (behavior.actor_dist: tanh_normal, the paper's actor, Supp. C.2): samples
    in (-1, 1); log_prob is the change of variables log N(u) - log(1 - tanh(u)^2) at a fresh
    tensor and at its own sample; exp(log_prob) is a density that the samples' histogram
    follows; the entropy estimate matches -E[log p] by quadrature; mode = tanh(mean)."""
    import math

    from dreamsac.nets import TanhNormal

    torch.manual_seed(0)
    mean, std = torch.tensor([[0.8, -1.5]], dtype=torch.float64), torch.tensor([[0.6, 1.0]], dtype=torch.float64)
    dist = TanhNormal(mean, std)
    assert dist.batch_shape == (1,) and dist.event_shape == (2,)
    assert torch.allclose(dist.mode, torch.tanh(mean))
    a = dist.sample((20000,))                                             # (S, 1, 2)
    assert a.shape == (20000, 1, 2) and (a.abs() < 1).all()
    # change of variables, independently of torch's transforms
    u = torch.distributions.Normal(mean, std).sample((500,))             # (500, 1, 2)
    expect = (torch.distributions.Normal(mean, std).log_prob(u) - torch.log1p(-torch.tanh(u) ** 2)).sum(-1)
    assert torch.allclose(dist.log_prob(torch.tanh(u).clone()), expect, atol=1e-6)
    own = dist.rsample((500,))
    lp = dist.log_prob(own)                                               # its own sample: cached u
    assert lp.shape == (500, 1) and torch.isfinite(lp).all()
    # stored actions rounded to +-1 (REINFORCE): clamped strictly inside, finite
    assert torch.isfinite(TanhNormal(mean.float(), std.float()).log_prob(torch.tensor([[1.0, -1.0]]))).all()
    # a sample that tanh rounds to 1 in float32 is still scored exactly from its u ~ N(12, 0.1)
    # (log N(u) + 2 u - 2 log 2 > 20, from the transform's cache), a stored copy of it by the clamp
    saturated = TanhNormal(torch.tensor([12.0]), torch.tensor([0.1]))
    a1 = saturated.rsample()
    assert a1.item() == 1.0 and saturated.log_prob(a1).item() > 20
    assert -1e4 < saturated.log_prob(a1.clone()).item() < -100

    # one dimension: density, histogram and entropy against quadrature on a grid of (-1, 1)
    m1, s1 = torch.tensor([0.8], dtype=torch.float64), torch.tensor([0.6], dtype=torch.float64)
    one = TanhNormal(m1, s1)
    y = torch.linspace(-1 + 1e-9, 1 - 1e-9, 200001, dtype=torch.float64)[:, None]   # (G, 1)
    p = one.log_prob(y).exp()                                             # (G,)
    assert abs(torch.trapezoid(p, y[:, 0]).item() - 1) < 1e-4
    samples = TanhNormal(m1.expand(200000, 1), s1.expand(200000, 1)).sample()[:, 0]
    edges = torch.linspace(-1, 1, 21, dtype=torch.float64)
    hist = torch.histc(samples, 20, -1, 1) / samples.numel()
    for i in range(20):
        inside = (y[:, 0] >= edges[i]) & (y[:, 0] <= edges[i + 1])
        assert abs(hist[i] - torch.trapezoid(p[inside], y[inside, 0])) < 0.005, i
    entropy = -torch.trapezoid(p * torch.log(p.clamp_min(1e-300)), y[:, 0]).item()
    estimate = TanhNormal(m1.expand(200000, 1), s1.expand(200000, 1)).entropy()   # (S,) one sample each
    assert estimate.shape == (200000,)
    assert abs(estimate.mean().item() - entropy) < 0.02, (estimate.mean().item(), entropy)
    base = torch.distributions.Normal(m1, s1).entropy().item()           # the squashing matters here
    assert abs(base - entropy) > 0.2
    # the estimate's gradient (the actor's entropy bonus, reparameterised) is the entropy's own
    def quadrature_entropy(m: float) -> float:
        q = TanhNormal(torch.tensor([m], dtype=torch.float64), s1).log_prob(y).exp()
        return -torch.trapezoid(q * torch.log(q.clamp_min(1e-300)), y[:, 0]).item()

    slope = (quadrature_entropy(0.8 + 1e-3) - quadrature_entropy(0.8 - 1e-3)) / 2e-3   # ~ -1.12: toward 0
    m2 = m1.clone().requires_grad_(True)
    TanhNormal(m2.expand(200000, 1), s1.expand(200000, 1)).entropy().mean().backward()
    assert math.isfinite(m2.grad.item()) and abs(m2.grad.item() - slope) < 0.05, (m2.grad.item(), slope)


def test_actor_distribution_contract_for_both_options():
    """Actor.forward gives a distribution with event shape (A,) and a greedy `mode` in [-1, 1]
    for normal and tanh_normal; rsample, sample, log_prob and entropy have the shapes the
    behaviour losses use."""
    from dreamsac.behavior import Actor
    from dreamsac.nets import TanhNormal

    torch.manual_seed(0)
    feat = torch.randn(7, 5, 3)                                           # (H, N, F)
    for dist_name, kind in (("normal", torch.distributions.Independent), ("tanh_normal", TanhNormal)):
        actor = Actor(3, 2, 16, 2, 0.1, 1.0, act="elu", dist=dist_name)
        dist = actor(feat)
        assert isinstance(dist, kind) and dist.batch_shape == (7, 5) and dist.event_shape == (2,)
        action = dist.rsample()
        assert action.shape == (7, 5, 2) and action.requires_grad
        assert dist.sample().shape == (7, 5, 2) and dist.mode.shape == (7, 5, 2) and dist.mode.abs().max() <= 1
        assert dist.log_prob(action.detach()).shape == (7, 5) and dist.entropy().shape == (7, 5)
    actor = Actor(3, 2, 16, 2, 0.1, 1.0, dist="tanh_normal")
    dist = actor(feat)
    assert torch.allclose(dist.mode, torch.tanh(dist.base_dist.mean))    # greedy: tanh of the base mean


@pytest.mark.slow
@pytest.mark.parametrize("actor_grad", ["reinforce", "dynamics"])
def test_tanh_normal_actor_learns_by_reinforce_and_by_backprop(one_thread, actor_grad):
    """ActorCritic.update with actor_dist: tanh_normal (and ELU MLPs) on the toy world model,
    by either estimator: every step is finite and the policy's mean action moves to the reward's
    optimum 0.5."""
    from dreamsac.behavior import ActorCritic
    from dreamsac.config import load_config
    from dreamsac.nets import TanhNormal

    torch.manual_seed(0)
    cfg = load_config(["tiny"], ["behavior.actor_dist=tanh_normal", "behavior.act=elu", f"behavior.actor_grad={actor_grad}",
                                 "behavior.actor_lr=1e-3", "behavior.critic_lr=1e-3", "behavior.horizon=4"])
    m = cfg.model
    ac, wm = ActorCritic(3, 1, cfg.behavior, m.units, m.layers, m.bins), _ToyWorldModel()
    assert ac.actor_grad == actor_grad and isinstance(ac.actor(torch.randn(2, 3)), TanhNormal)
    at_optimum = torch.tensor([[0.5, 0.5, 1.0]]).expand(4000, 3)         # a state of the toy's imagination
    with torch.no_grad():
        before = ac.actor(at_optimum).sample().mean().item()
    rewards = []
    for _ in range(150):
        metrics = ac.update(wm, {"x": torch.randn(128, 3)}, torch.ones(128))
        assert all(torch.isfinite(torch.as_tensor(v)) for v in metrics.values()), metrics
        rewards.append(float(metrics["ac/imag_reward"]))
    with torch.no_grad():
        after = ac.actor(at_optimum).sample().mean().item()
    assert abs(before - 0.5) > 0.3 and abs(after - 0.5) < 0.1, (before, after)
    assert rewards[0] < -0.4 and rewards[-1] > -0.1, (rewards[0], rewards[-1])


def test_paper_actor_and_critic_are_4x256_elu_mlps_in_a_built_agent(one_thread, make):
    """An agent built with the paper preset's behaviour (here under `tiny` sizes, on the pendulum
    probe) has task and intrinsic actors and critics of 4 hidden layers of 256 with ELU (Supp. C.2),
    a tanh-Gaussian actor whose greedy action is tanh of its base mean, while the world model's
    heads keep model.units and SiLU."""
    import numpy as np
    from torch import nn

    from dreamsac.agent import Agent, obs_shapes
    from dreamsac.config import load_config
    from dreamsac.nets import TanhNormal

    env = make("probe:pendulum")
    cfg = load_config(["paper", "tiny"], ["env.name=probe:pendulum", "explore.kind=rnd"])
    torch.manual_seed(0)
    agent = Agent(obs_shapes(env.observation_space), env.action_space.shape[0], cfg)
    F, A = agent.wm.dynamics.feat_dim, env.action_space.shape[0]

    def shape(net):  # [(in, out)] of each Linear, and the activations between them
        linears = [(m.in_features, m.out_features) for m in net if isinstance(m, nn.Linear)]
        return linears, [type(m) for m in net if isinstance(m, (nn.ELU, nn.SiLU, nn.ReLU))]

    hidden = [(F, 256), (256, 256), (256, 256), (256, 256)]
    for ac in (agent.ac, agent.explorer.ac):
        assert shape(ac.actor.net) == (hidden + [(256, 2 * A)], [nn.ELU] * 4)
        assert shape(ac.critic.net) == (hidden + [(256, cfg.model.bins)], [nn.ELU] * 4)
        assert shape(ac.slow_critic.net) == shape(ac.critic.net)
    assert shape(agent.wm.reward_head) == ([(F, 64), (64, cfg.model.bins)], [nn.SiLU])

    obs, _ = env.reset(seed=0)
    obs = {"image": obs["image"][None], "is_first": np.ones(1, bool)}
    state = agent.initial_policy_state(1)
    torch.manual_seed(1)  # the latent is sampled also when acting greedily
    greedy, (latent, _) = agent.policy(obs, state, explore=False)
    with torch.no_grad():
        dist = agent.behavior_actor(agent.wm.dynamics.feat(latent))
    assert isinstance(dist, TanhNormal)
    np.testing.assert_allclose(greedy, torch.tanh(dist.base_dist.mean).numpy(), atol=1e-6)
