import copy

import pytest
import torch
from torch import nn

from dreamsac.explore import (
    EXPLORATIONS,
    ICM,
    RND,
    Plan2Explore,
    RunningStd,
    SymmetryCuriosity,
    anneal_weight,
    combine,
    slots_from_feat,
)
from dreamsac.world_model.hamiltonian import InvariantHamiltonian


pytestmark = pytest.mark.usefixtures("one_thread")


class QuadraticH(nn.Module):
    """H(q, p) = sum(p^2) / 2 + scale * sum(q^2): (B, N, D) x2 -> (B,)."""

    def __init__(self, scale: float = 1.0):
        super().__init__()
        self.scale = nn.Parameter(torch.tensor(scale))

    def forward(self, q, p):
        return 0.5 * p.square().sum((-1, -2)) + self.scale * q.square().sum((-1, -2))


def fit(module, loss_fn, steps, lr=1e-3):
    opt = torch.optim.Adam(module.parameters(), lr=lr)
    for _ in range(steps):
        opt.zero_grad()
        loss_fn().backward()
        opt.step()


# ----------------------------------------------------------------------------- schedule
def test_anneal_weight_ends_midpoint_and_disabled():
    assert anneal_weight(0, 2e5) == 0.0
    assert anneal_weight(1e5, 2e5) == pytest.approx(0.5)
    assert anneal_weight(2e5, 2e5) == 1.0
    assert anneal_weight(5e6, 2e5) == 1.0  # clipped above
    assert anneal_weight(-10, 2e5) == 0.0  # clipped below
    assert anneal_weight(0, 0) == 1.0 and anneal_weight(7, -1) == 1.0


def test_combine_and_names():
    r_rnd, r_sym = torch.tensor([1.0, 2.0]), torch.tensor([3.0, -1.0])
    assert torch.equal(combine(r_rnd, r_sym, 0.0), r_rnd)
    assert torch.equal(combine(r_rnd, r_sym, 1.0), r_sym)
    assert torch.allclose(combine(r_rnd, r_sym, 0.25), torch.tensor([1.5, 1.25]))
    assert EXPLORATIONS == ("symmetry", "rnd", "icm", "plan2explore", "random")


# ----------------------------------------------------------------------------- running std
def test_running_std_known_stream_and_batching():
    gen = torch.Generator().manual_seed(0)
    data = 3.0 + 2.0 * torch.randn(20000, generator=gen, dtype=torch.float64)
    batched, whole = RunningStd(), RunningStd()
    for chunk in torch.split(data, [1, 7, 992, 3000, 16000]):
        batched.update(chunk)
    whole.update(data)
    assert batched.count.item() == 20000
    assert abs(batched.mean.item() - 3.0) < 0.05 and abs(batched.std.item() - 2.0) < 0.05
    assert torch.allclose(batched.mean, whole.mean, rtol=1e-12, atol=0)
    assert torch.allclose(batched.var, whole.var, rtol=1e-12, atol=0)
    assert torch.allclose(whole.var, data.var(correction=0), rtol=1e-12)


def test_running_std_normalize_divides_only_and_standardize_float32():
    rs = RunningStd(shape=(2,))
    x = torch.tensor([[1.0, 10.0], [3.0, 30.0], [5.0, 50.0]])  # float32, (3, 2)
    assert torch.allclose(rs.normalize(x), x)  # identity before any data
    rs.update(x)
    std = x.var(0, correction=0).sqrt()  # (2,)
    assert torch.allclose(rs.normalize(x), x / std)  # no mean subtraction
    assert torch.allclose(rs.standardize(x), (x - x.mean(0)) / std)
    assert rs.normalize(x).dtype == torch.float32
    state = RunningStd(shape=(2,))
    state.load_state_dict(rs.state_dict())
    assert torch.equal(state.mean, rs.mean) and torch.equal(state.count, rs.count)


# ----------------------------------------------------------------------------- symmetry
def shift_p(z, a):
    """A hand-checkable flow: p <- p + a (one action dim per slot dim), q unchanged."""
    q, p = z.chunk(2, -1)
    return torch.cat((q, p + a[:, None, :]), -1)


def test_symmetry_reward_hand_computed():
    cur = SymmetryCuriosity(QuadraticH(1.0), smooth=0.1)
    # T = 2, B = 1, N = 2 slots, D = 1: z = [q, p] per slot; A = 1
    z = torch.tensor([
        [[[1.0, 0.0], [0.0, 1.0]]],  # p = (0, 1)
        [[[0.0, 2.0], [1.0, 0.0]]],  # p = (2, 0)
        [[[0.0, 0.0], [0.0, 1.0]]],  # unused: the reward needs Z_0 .. Z_{T-1}
    ])  # (3, 1, 2, 2)
    action = torch.tensor([[[1.0]], [[-1.0]]])  # (2, 1, 1)
    prev = torch.tensor([[0.0]])  # (1, 1)
    r = cur.reward(z, action, prev, shift_p)
    # K = sum p^2 / 2: t=0: p (1, 2) vs (0, 1) -> |2.5 - 0.5| - 0.1 * 1 = 1.9
    #                  t=1: p (1, -1) vs (2, 0) -> |1 - 2| - 0.1 * 4 = 0.6
    assert r.shape == (2, 1)
    assert torch.allclose(r, torch.tensor([[1.9], [0.6]]))
    assert torch.allclose(cur.work(z), torch.tensor([[1.5], [2.5]]))  # the real-data diagnostic
    assert not r.requires_grad


def test_symmetry_reward_is_detached_and_batched():
    cur = SymmetryCuriosity(QuadraticH(0.5))
    z = torch.randn(4, 3, 2, 6, requires_grad=True)  # (T+1, B, N, 2D)
    r = cur.reward(z, torch.randn(3, 3, 3), torch.zeros(3, 3), shift_p)
    assert r.shape == (3, 3) and not r.requires_grad
    feat = torch.cat((torch.randn(4, 3, 5), z.detach().flatten(-2)), -1)  # (T+1, B, deter + N * 2D)
    assert torch.equal(slots_from_feat(feat, 5, 2), z.detach())


class Oscillator(nn.Module):
    """Harmonic oscillator H = (|q|^2 + |p|^2) / 2 over all slots and dims: conservative."""

    def forward(self, q, p):
        return 0.5 * (q.square() + p.square()).sum((-2, -1))


def oscillator_flow(force: float, dt: float = 0.1):
    """The imagination integrator (leapfrog) on the oscillator, g(q) a = force * a on every p."""
    from dreamsac.world_model import leapfrog_step

    def g(q):
        return torch.full((*q.shape, 1), force, dtype=q.dtype)

    def flow(z, a):
        q, p = z.chunk(2, -1)
        return torch.cat(leapfrog_step(Oscillator(), g, q, p, a, dt), -1)
    return flow


def test_symmetry_reward_pays_the_action_not_the_integrators_drift():
    """On a conservative H the leapfrog step drifts H by itself (the paper's literal
    |H(Z_{t+1}) - H(Z_t)| pays that drift for a zero action); r_sym's work term is measured
    against the zero-action step, so a zero action earns 0 while a push earns its work."""
    torch.manual_seed(0)
    z = torch.randn(6, 8, 3, 8, dtype=torch.float64)   # (T+1, B, N, 2D)
    zero = torch.zeros(5, 8, 1, dtype=torch.float64)
    push = torch.ones(5, 8, 1, dtype=torch.float64)
    flow, cur = oscillator_flow(force=2.0), SymmetryCuriosity(Oscillator(), smooth=0.0)
    drift = (Oscillator()(*flow(z[0], zero[0]).chunk(2, -1)) - Oscillator()(*z[0].chunk(2, -1))).abs()
    assert drift.mean() > 1e-4                                   # the literal form pays this
    assert cur.reward(z, zero, zero[0], flow).abs().max() < 1e-9
    assert (cur.action_work(z[:5], zero, flow) < 1e-9).all()
    assert (cur.reward(z, push, push[0], flow) > 10 * drift.mean()).float().mean() > 0.5


def test_symmetry_reward_of_a_constant_force_is_its_power_times_dt():
    torch.manual_seed(0)
    dt, force = 0.1, 0.2
    q = 0.3 * torch.randn(1, 4, 3, 4, dtype=torch.float64)
    p = 1.0 + 0.1 * torch.randn(1, 4, 3, 4, dtype=torch.float64)
    z = torch.cat((q, p), -1).repeat(2, 1, 1, 1)       # (T+1 = 2, B = 4, N = 3, 2D = 8)
    a = torch.ones(1, 4, 1, dtype=torch.float64)
    r = SymmetryCuriosity(Oscillator(), smooth=0.0).reward(z, a, a[0], oscillator_flow(force, dt))
    q_dot = p[0]                                       # dH/dp of the oscillator
    expected = (force * q_dot).sum((-2, -1)).abs() * dt   # |F . q_dot| dt, (B,)
    assert torch.allclose(r[0], expected, rtol=0.05), (r, expected)


def test_symmetry_reward_inherits_the_invariance_of_h():
    """With the SE(3)-invariant H and a flow that commutes with the group (p <- p + a, the push
    a transformed like p), r_sym of a moved and rotated scene with the rotated pushes equals
    r_sym of the original: the explorer cannot earn by looking at the scene from elsewhere.
    Different pushes earn differently, so the equality is not that of a constant."""
    from dreamsac.world_model.se3 import apply_se3, random_se3

    torch.manual_seed(0)
    h = InvariantHamiltonian(num_slots=3, dim=64, layers=1, heads=2, width=16).double()
    cur = SymmetryCuriosity(h, smooth=0.01)
    T, B, N, D = 3, 2, 3, 64
    z = torch.randn(T + 1, B, N, 2 * D, dtype=torch.float64)
    action = torch.randn(T, B, D, dtype=torch.float64)           # one push per p dimension
    r = cur.reward(z, action, torch.zeros(B, D, dtype=torch.float64), shift_p)
    rot, trans = random_se3(1, generator=torch.Generator().manual_seed(3), translation_scale=2.0)
    flat = z.reshape(-1, N, 2 * D)
    q2, p2 = apply_se3(*flat.chunk(2, -1), rot[0], trans[0])
    z2 = torch.cat((q2, p2), -1).reshape(z.shape)
    _, a2 = apply_se3(torch.zeros(T * B, 1, D, dtype=torch.float64), action.reshape(T * B, 1, D), rot[0], trans[0])
    r2 = cur.reward(z2, a2.reshape(T, B, D), torch.zeros(B, D, dtype=torch.float64), shift_p)
    assert torch.allclose(r2, r, rtol=1e-6, atol=1e-9), (r, r2)
    other = cur.reward(z, 2.0 * action, torch.zeros(B, D, dtype=torch.float64), shift_p)
    assert (other - r).abs().min() > 1e-6


def test_symmetry_reward_work_term_is_in_units_of_its_spread():
    """r~_sym = W / sigma_W - lambda_s ||a_t - a_{t-1}||^2: an H a thousand times smaller (as
    g(q)'s 1e-3 initialisation gives) earns the same reward once its running std has seen the
    same states, so lambda_s weighs smoothness against a unit-scale work term whatever H's scale."""
    from dreamsac.explore.streams import SymmetryStream

    def stream(scale):
        h = QuadraticH(scale)
        flow = lambda z, a: shift_p(z, a[..., :1].expand(-1, z.shape[-1] // 2))   # a push on every p
        return SymmetryStream(feat_dim=5 + 2 * 4, image_size=16, units=16, layers=1, hamiltonian=_Scaled(h, scale),
                              flow=flow, deter=5, slots=2, t_anneal=1.0, smooth=0.01, rnd_feat=8, rnd_width=4)

    torch.manual_seed(0)
    feat = torch.randn(6, 32, 5 + 2 * 4)                          # (H+1, N, deter + slots x 2D)
    action = torch.rand(5, 32, 2) * 2 - 1
    rewards = {}
    for scale in (1.0, 1e-3):
        torch.manual_seed(1)                                      # the same RND head in both
        st = stream(scale)
        st.progress(10)                                           # w = 1: r_sym alone
        st.reward(feat, action)                                   # the running std sees the states
        rewards[scale], metrics = st.reward(feat, action)
    assert metrics["explore/work_raw"] < 1e-2                     # raw W of the small H is tiny ...
    assert torch.allclose(rewards[1.0], rewards[1e-3], rtol=1e-4, atol=1e-5)   # ... but pays the same
    penalty = 0.01 * (action - torch.cat((action[:1], action[:-1]))).square().sum(-1)
    assert (rewards[1.0] + penalty).mean() > 10 * penalty.mean()   # the work term is not dwarfed


class _Scaled(nn.Module):
    """H scaled by a constant: scale x (|p|^2 / 2 + scale0 |q|^2)."""

    def __init__(self, h, scale):
        super().__init__()
        self.h, self.scale = h, scale

    def forward(self, q, p):
        return self.scale * self.h(q, p)


def test_ema_target_rate_and_reward_uses_target():
    source = nn.Sequential(nn.Linear(3, 4), nn.BatchNorm1d(4))
    cur = SymmetryCuriosity(source, ema=0.1)
    assert all(not p.requires_grad for p in cur.target.parameters())
    old = [p.clone() for p in cur.target.parameters()]
    with torch.no_grad():
        for p in source.parameters():
            p.add_(torch.randn_like(p))
        source[1].running_mean.fill_(2.0)
    cur.update_target(source)
    for o, t, s in zip(old, cur.target.parameters(), source.parameters()):
        assert torch.equal(t, 0.9 * o + 0.1 * s)
        assert not torch.allclose(t, s)
    assert torch.equal(cur.target[1].running_mean, source[1].running_mean)

    h = QuadraticH(1.0)
    cur = SymmetryCuriosity(h, smooth=0.0, ema=0.5)
    with torch.no_grad():
        h.scale.fill_(3.0)  # the source changes; the target keeps scale 1 until updated
    z = torch.tensor([[[[1.0, 0.0]]], [[[0.0, 0.0]]]])  # (2, 1, 1, 2): q = 1
    move_q = lambda z, a: z * torch.tensor([0.0, 1.0]) + torch.tensor([2.0, 0.0]) * a[:, None]  # q <- 2a
    a1 = torch.ones(1, 1, 1)                              # q: 2 with the action, 0 without
    assert torch.allclose(cur.reward(z, a1, a1[0], move_q), torch.tensor([[4.0]]))  # 1 * 2^2
    cur.update_target(h)  # scale 0.5 * 1 + 0.5 * 3 = 2
    assert torch.allclose(cur.reward(z, a1, a1[0], move_q), torch.tensor([[8.0]]))


# ----------------------------------------------------------------------------- RND
def test_rnd_predictor_learns_target_fixed():
    torch.manual_seed(0)
    rnd = RND(size=16, feat=16, width=8, stages=2)
    images = torch.randint(0, 256, (64, 16, 16, 3), dtype=torch.uint8)
    rnd.update_obs_stats(images.reshape(8, 8, 16, 16, 3))  # arbitrary leading dims
    seen, unseen = images[:1], images[1:9]
    target_before = copy.deepcopy(rnd.target.state_dict())
    assert rnd.reward(images.reshape(4, 16, 16, 16, 3)).shape == (4, 16)
    r0 = rnd.reward(seen)
    fit(rnd, lambda: rnd.loss(seen), steps=50, lr=1e-2)
    r1 = rnd.reward(seen)
    assert r1.item() < 0.05 * r0.item()
    assert rnd.reward(unseen).min().item() > 20 * r1.item()  # novelty stays high
    for k, v in rnd.target.state_dict().items():
        assert torch.equal(v, target_before[k])
    assert all(not p.requires_grad for p in rnd.target.parameters())
    assert not rnd.reward(seen).requires_grad and rnd.loss(seen).requires_grad


# ----------------------------------------------------------------------------- ICM / P2E
def mapping_data(n=64, feat_dim=6, action_dim=2, target_dim=4, seed=0):
    gen = torch.Generator().manual_seed(seed)
    feat = torch.randn(n, feat_dim, generator=gen)
    action = torch.rand(n, action_dim, generator=gen) * 2 - 1
    w = torch.randn(feat_dim + action_dim, target_dim, generator=gen)
    target = torch.tanh(torch.cat((feat, action), -1) @ w)
    return feat, action, target


def test_icm_shapes_and_reward_falls():
    torch.manual_seed(0)
    feat, action, target = mapping_data()
    icm = ICM(6, 2, 4, units=32)
    r0 = icm.reward(feat, action, target)
    assert r0.shape == (64,) and not r0.requires_grad
    assert icm.reward(feat.reshape(4, 16, 6), action.reshape(4, 16, 2), target.reshape(4, 16, 4)).shape == (4, 16)
    fit(icm, lambda: icm.loss(feat, action, target), steps=200, lr=3e-3)
    assert icm.reward(feat, action, target).mean() < 0.1 * r0.mean()


def test_plan2explore_members_differ_and_agree_after_training():
    torch.manual_seed(0)
    feat, action, target = mapping_data()
    p2e = Plan2Explore(6, 2, 4, members=5, units=32)
    preds = p2e(feat, action)
    assert preds.shape == (5, 64, 4)
    assert p2e(feat.reshape(4, 16, 6), action.reshape(4, 16, 2)).shape == (5, 4, 16, 4)
    assert not torch.allclose(preds[0], preds[1])  # members start from their own init
    d0 = p2e.reward(feat, action)
    assert d0.shape == (64,) and (d0 > 0).all() and not d0.requires_grad
    assert torch.allclose(d0, preds.detach().var(0, correction=0).mean(-1))
    fit(p2e, lambda: p2e.loss(feat, action, target), steps=200, lr=3e-3)
    assert p2e.reward(feat, action).mean() < 0.05 * d0.mean()
    err = (p2e(feat, action) - target).square().mean((1, 2))  # (M,): every member learned
    assert (err < 0.05).all()


@pytest.mark.parametrize("kind", ["symmetry", "rnd", "icm", "plan2explore", "random"])
def test_checkpoints_from_before_the_streams_still_load(kind):
    """An agent state saved before the streams (stream modules and `step` directly on the
    explorer) loads into today's layout with every value in place."""
    from dreamsac.agent import Agent
    from dreamsac.config import load_config

    method = "dreamsac" if kind in ("symmetry", "plan2explore") else "dreamerv3"
    make = lambda seed: (torch.manual_seed(seed), Agent({"image": (64, 64, 3)}, 2, load_config(
        ["tiny"], [f"method={method}", f"explore.kind={kind}"])))[1]
    saved = make(0).state_dict()
    old = {k.replace("explorer.stream.", "explorer.", 1): v for k, v in saved.items()}
    if kind == "random":
        old["explorer.step"] = torch.tensor(7)          # the old behaviour had `step` even here
    assert any(k.startswith("explorer.stream.") for k in saved) == (kind != "random")
    agent = make(1)
    agent.load_state_dict(old)
    for k, v in agent.state_dict().items():
        assert torch.equal(v, saved[k]), k


# ----------------------------------------------------------------------------- intrinsic actor
class PushWorld(nn.Module):
    """A fixed toy world model for the intrinsic actor: one slot z = [q, p], q, p in R^2, the
    oscillator H = (|q|^2 + |p|^2) / 2, and an Euler step whose input matrix g pushes p_0 hard
    with action 0 and p_1 weakly with action 1. From p = (1, 1) the work an action does is
    largest for a = (+1, .): pushing along p_0's motion, which also grows p_0, and with it the
    next step's work. feat = [h, z] with a constant h of `deter` zeros."""

    def __init__(self, deter: int, dt: float = 0.1):
        super().__init__()
        self.hamiltonian, self.deter, self.dt, self.feat_dim = Oscillator(), deter, dt, deter + 4
        self.register_buffer("g", torch.tensor([[10.0, 0.0], [0.0, 0.5]]))   # (D, A)

    def flow(self, z, a):                                    # (M, 1, 4), (M, A) -> (M, 1, 4)
        q, p = z.chunk(2, -1)
        return torch.cat((q + self.dt * p, p + self.dt * (-q + (a @ self.g.T)[:, None])), -1)

    def img_step(self, state, action):
        return {"stoch": self.flow(state["stoch"], action.clamp(-1, 1))}

    def feat(self, state):
        z = state["stoch"].flatten(-2)
        return torch.cat((z.new_zeros(*z.shape[:-1], self.deter), z), -1)

    def fp32_modules(self):
        return (self.hamiltonian,)


class PushWorldModel(nn.Module):
    def __init__(self, deter: int):
        super().__init__()
        self.dynamics = PushWorld(deter)

    def cont_logits(self, feat):
        return feat.new_full(feat.shape[:-1], 10.0)          # never ends


@pytest.mark.slow
@pytest.mark.parametrize("task_estimator", ["dynamics", "reinforce"])
def test_intrinsic_actor_learns_to_do_the_most_work(task_estimator):
    """The symmetry explorer's actor, built as pretraining builds it, on a fixed toy H and g:
    its mean action moves to the direction that does the most work, whatever estimator the task
    actor uses (the intrinsic one is REINFORCE: its reward carries no gradient)."""
    from dreamsac.config import load_config
    from dreamsac.explore.behavior import intrinsic_behavior

    torch.manual_seed(0)
    cfg = load_config(["tiny"], ["method=dreamsac", "explore.kind=symmetry", "dreamsac.slots=1",
                                 "explore.t_anneal=1", f"behavior.actor_grad={task_estimator}",
                                 "behavior.actor_lr=1e-3", "behavior.critic_lr=1e-3"])
    wm = PushWorldModel(cfg.model.deter)
    explorer = intrinsic_behavior(wm, 2, cfg, "cpu")
    explorer.stream.progress(100)                            # w_t = 1: r_sym alone
    N = 64
    z = torch.cat((0.1 * torch.randn(N, 1, 2), 1.0 + 0.1 * torch.randn(N, 1, 2)), -1)   # q ~ 0, p ~ (1, 1)
    start, cont = {"stoch": z}, torch.ones(N)
    mean = lambda: explorer.ac.actor(wm.dynamics.feat(start)).mean.mean(0)           # (A,)
    with torch.no_grad():
        before = mean()
    for _ in range(200):
        metrics = explorer.actor_critic_step(wm, start, cont)
    with torch.no_grad():
        after = mean()
    print(before, after)
    assert float(after[0]) > 0.9, (before, after)            # toward a_0 = +1
    assert float(after[0]) - float(before[0]) > 0.15
    assert metrics["explore/work_raw"] > 0
