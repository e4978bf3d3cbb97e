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
