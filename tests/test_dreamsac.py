"""The DreamSAC world model inside the shared agent: shapes, gradient flow, slot identity. The
research variants of it (research.variants) are tested in tests/test_research.py."""

import math

import numpy as np
import pytest
import torch

from dreamsac.agent import Agent
from dreamsac.config import load_config
from dreamsac.explore import slots_from_feat
from dreamsac.world_model.hssm import HamiltonianSSM
from dreamsac.world_model.model import WorldModel
from worldmodel_checks import batch, check_one_update, check_vector_field, check_view_seed, first_step_grads, wm_grads


pytestmark = pytest.mark.usefixtures("one_thread")


def make(overrides=(), goal=False):
    torch.manual_seed(0)
    space = {"image": (64, 64, 3), **({"goal": (3,)} if goal else {})}
    return Agent(space, 2, load_config(["tiny"], ["method=dreamsac", *overrides]))


@pytest.mark.parametrize("overrides", [[], ["dreamsac.encoder=cnn"], ["dreamsac.hamiltonian=mlp"],
                                       ["dreamsac.separable=true"]])
def test_one_update_shapes_and_gradient_flow(overrides):
    """(Each research variant's update: tests/test_research.py.)"""
    agent = make(overrides, goal=True)
    metrics, moved = check_one_update(agent, batch(goal=True))
    assert type(agent.wm) is WorldModel and type(agent.wm.dynamics) is HamiltonianSSM   # no research variant
    # the dynamics loss reaches H and g through the Euler step (second-order graph)
    assert moved("wm.dynamics.hamiltonian") and moved("wm.dynamics.input_matrix")
    assert "dyn/abs_delta_h" in metrics and "dyn/energy_drift" in metrics


def test_gamma_zero_removes_the_view_loss():
    agent = make(["model.loss_scales.vr=0"])
    assert agent.wm.vr_head is None
    assert "wm/vr_loss" not in agent.train_step(batch())


def test_slot_order_is_stable_across_time_steps():
    """Slot i at t+1 is computed from slot i at t: the prior step and the SAVi correction are
    both permutation-equivariant in the slots, so a slot keeps its index (and object) over time."""
    agent = make()
    dyn, enc = agent.wm.dynamics, agent.wm.encoder
    d = agent.to_torch(batch(B=2, T=1))
    perm = torch.tensor([2, 0, 1])
    with torch.no_grad():
        tokens = agent.wm.embed(d)[:, 0]                            # (B, L, D)
        z = torch.randn(2, 3, 32)
        deter = torch.randn(2, agent.cfg.model.deter)
        mean, std = enc.posterior(tokens, z, deter)
        mean_p, std_p = enc.posterior(tokens, z[:, perm], deter)
    assert torch.allclose(mean_p, mean[:, perm], atol=1e-5) and torch.allclose(std_p, std[:, perm], atol=1e-5)
    assert not torch.allclose(mean[:, 0], mean[:, 1], atol=1e-3)  # slots are not interchangeable
    action = torch.randn(2, 2)
    with torch.no_grad():
        nxt = dyn.step_mean(z, action, "euler")
        nxt_p = dyn.step_mean(z[:, perm], action, "euler")
    assert torch.allclose(nxt_p, nxt[:, perm], atol=1e-5)


@pytest.mark.parametrize("train,imag", [(None, None), ("leapfrog", "euler"), ("euler", "symplectic_euler")])
def test_integrators_are_selected_by_config(train, imag, integrator_calls):
    """The posterior filter steps the prior with dreamsac.train_integrator (world-model
    training's `observe`, acting's `obs_step`), imagination (`img_step` with no integrator, as
    ActorCritic.imagine calls it) with dreamsac.imag_integrator: counted by spies on the
    integrators the model calls, and swapping the two keys swaps the counts. None: the
    defaults, euler and leapfrog (Supp. B.2; docs/evaluation.md)."""
    overrides = [f"dreamsac.train_integrator={train}", f"dreamsac.imag_integrator={imag}"] if train else []
    train, imag = train or "euler", imag or "leapfrog"
    agent = make(overrides)
    wm, T, H = agent.wm, 5, 3
    d = agent.to_torch(batch(B=2, T=T))
    calls = integrator_calls
    with torch.no_grad():
        post, _ = wm.dynamics.observe(wm.embed(d), d["action"], d["is_first"])
    assert calls == {train: T}                           # one filter step per frame
    calls.clear()
    wm.loss(d)                                           # the whole world-model loss (no research term):
    assert calls == {train: T + 1}                       # the filter and L_vr's view seed (`view_seed`)
    calls.clear()
    obs = {"image": batch(B=2, T=1)["image"][:, 0], "is_first": np.ones(2, bool)}
    agent.policy(obs, agent.initial_policy_state(2))     # acting: one filter step
    assert calls == {train: 1}
    calls.clear()
    start = {k: v.reshape(-1, *v.shape[2:]) for k, v in post.items()}
    with torch.no_grad():
        agent.ac.imagine(wm, start, H)                   # imagination
    assert calls == {imag: H}
    with pytest.raises(ValueError, match="unknown integrator 'rk4'.*euler"):
        make(["dreamsac.imag_integrator=rk4"])
    with pytest.raises(ValueError, match="unknown dreamsac.hamiltonian 'gnn'"):
        make(["dreamsac.hamiltonian=gnn"])


def test_first_order_imagination_keeps_the_forward_pass_and_the_world_model_loss(saved_tensor_bytes):
    """dreamsac.imag_second_order=false drops only the backprop actor's gradient through dH:
    the imagined trajectory, and every world-model gradient (the filter trains H through dH),
    are unchanged; the actor still gets a gradient, a different one, and the graph is smaller."""
    data = batch()
    out = {}
    for second in ("true", "false"):
        agent = make([f"dreamsac.imag_second_order={second}", "behavior.actor_grad=dynamics"])
        d = agent.to_torch(data)
        loss, post, _ = agent.wm.loss(d)
        wm_grads = torch.autograd.grad(loss, [p for p in agent.wm.parameters() if p.requires_grad],
                                       allow_unused=True)
        start = {k: v.detach().reshape(-1, *v.shape[2:]) for k, v in post.items()}
        torch.manual_seed(1)
        traj = agent.ac.imagine(agent.wm, start, 5)
        (actor_grad,) = torch.autograd.grad(traj["feat"][-1].square().sum(), [agent.ac.actor.net[0].weight])
        saved = saved_tensor_bytes(lambda: agent.ac.imagine(agent.wm, start, 5)["feat"].sum())
        out[second] = traj["feat"].detach(), wm_grads, actor_grad, saved
    (f1, g1, a1, s1), (f2, g2, a2, s2) = out["true"], out["false"]
    assert torch.allclose(f1, f2, atol=1e-6)
    assert all((x is None and y is None) or torch.equal(x, y) for x, y in zip(g1, g2))
    assert a2.abs().sum() > 0 and not torch.allclose(a1, a2)
    assert s2 < 0.8 * s1, (s1, s2)


@pytest.mark.parametrize("precision", ["float32", "bfloat16"])
def test_imagination_records_no_gradient_for_h_and_g_weights(precision, monkeypatch, saved_tensor_bytes):
    """ActorCritic.loss imagines with H_phi and g(q) frozen (optim.frozen on
    dynamics.fp32_modules()): the actor's and critic's gradients are exactly those of the loss
    without it, autograd saves fewer bytes (no inputs of H's weight gradients, in the leapfrog's
    second order too; under bf16 autocast as well, which caches only casts of weights that
    require grad, and H runs in fp32), and afterwards every parameter requires grad again,
    except one frozen before (as adaptation does)."""
    import contextlib

    import dreamsac.behavior as behavior

    agent = make([f"precision={precision}"])
    assert agent.wm.dynamics.fp32_modules() == (agent.wm.dynamics.hamiltonian, agent.wm.dynamics.input_matrix)
    d = agent.to_torch(batch())
    _, post, _ = agent.wm.loss(d)
    start = {k: v.detach().reshape(-1, *v.shape[2:]) for k, v in post.items()}
    cont = torch.ones(start["deter"].shape[0])
    held = next(agent.wm.dynamics.input_matrix.parameters())
    held.requires_grad_(False)
    flags = [p.requires_grad for p in agent.parameters()]
    params = [*agent.ac.actor.parameters(), *agent.ac.critic.parameters()]

    def loss():
        torch.manual_seed(1)
        with agent.autocast():
            actor_loss, critic_loss, _ = agent.ac.loss(agent.wm, start, cont)
        return actor_loss + critic_loss

    def grads_and_bytes():
        grads = torch.autograd.grad(loss(), params)
        return grads, saved_tensor_bytes(loss)

    frozen_grads, frozen_bytes = grads_and_bytes()
    assert [p.requires_grad for p in agent.parameters()] == flags
    assert not held.requires_grad
    monkeypatch.setattr(behavior, "frozen", lambda *modules: contextlib.nullcontext())
    plain_grads, plain_bytes = grads_and_bytes()
    assert all(torch.equal(a, b) for a, b in zip(frozen_grads, plain_grads))
    assert any(g.abs().sum() > 0 for g in frozen_grads[:len(list(agent.ac.actor.parameters()))])
    assert frozen_bytes < 0.9 * plain_bytes, (frozen_bytes, plain_bytes)


def test_kl_of_diagonal_gaussians_hand_computed():
    kl = make().wm.dynamics.kl

    a = {"mean": torch.zeros(1, 1, 2), "std": torch.ones(1, 1, 2)}
    b = {"mean": torch.tensor([[[1.0, 0.0]]]), "std": torch.tensor([[[1.0, 2.0]]])}
    # KL(N(0,1) || N(1,1)) = 0.5 ; KL(N(0,1) || N(0,4)) = ln 2 + 1/8 - 1/2
    expected = 0.5 + (np.log(2.0) + 1 / 8 - 0.5)
    assert torch.allclose(kl(a, b), torch.tensor([expected], dtype=torch.float32))
    assert kl(a, a).item() == 0.0


def test_hold_is_the_no_change_prior_of_both_models():
    """`hold(prev, prior)`, evaluation's "copy" prior: the prior's other fields with prev's
    latent distribution, so that its KL to a posterior that did not change is 0, and it
    differs from the learned prior's KL when the posterior moved."""
    from dreamsac.world_model.hssm import HamiltonianSSM
    from dreamsac.world_model.rssm import RSSM

    kl = make().wm.dynamics.kl
    g = torch.Generator().manual_seed(0)
    prev = {"mean": torch.randn(4, 3, 8, generator=g), "std": torch.rand(4, 3, 8, generator=g) + 0.1}
    prior = {"deter": torch.zeros(4, 5), "mean": torch.randn(4, 3, 8, generator=g), "std": torch.full((4, 3, 8), 0.7)}
    held = HamiltonianSSM.hold(prev, prior)
    assert held["mean"] is prev["mean"] and held["std"] is prior["std"] and held["deter"] is prior["deter"]
    same = {"mean": prev["mean"], "std": prior["std"]}
    assert torch.allclose(kl(same, held), torch.zeros(4))
    moved = {"mean": prev["mean"] + 1.0, "std": prior["std"]}
    # KL of N(m + 1, s) to N(m, s) over 24 dimensions: 24 / (2 s^2)
    assert torch.allclose(kl(moved, held), torch.full((4,), 24 / (2 * 0.49)))
    logits = torch.log_softmax(torch.randn(4, 2, 5, generator=g), -1)
    rprior = {"deter": torch.zeros(4, 5), "logits": torch.log_softmax(torch.randn(4, 2, 5, generator=g), -1)}
    rheld = RSSM.hold({"logits": logits}, rprior)
    assert torch.allclose(RSSM.kl({"logits": logits}, rheld), torch.zeros(4), atol=1e-6)
    assert (RSSM.kl({"logits": logits}, rprior) > 1e-3).all()


def test_average_is_the_best_constant_prior_of_both_models():
    """`average(states)`, evaluation's "mean" prior: for each model, no other constant latent
    distribution has a lower mean KL from the states (checked against random perturbations)."""
    from dreamsac.world_model.hssm import HamiltonianSSM
    from dreamsac.world_model.rssm import RSSM

    kl = make().wm.dynamics.kl
    g = torch.Generator().manual_seed(1)
    post = {"mean": torch.randn(6, 3, 8, generator=g), "std": torch.rand(6, 3, 8, generator=g) + 0.1}
    prior = {"deter": torch.zeros(6, 5), "mean": torch.zeros(6, 3, 8), "std": torch.full((6, 3, 8), 0.7)}
    avg = HamiltonianSSM.average(post)
    assert avg["mean"].shape == (1, 3, 8) and torch.allclose(avg["mean"][0], post["mean"].mean(0))
    best = kl(post, HamiltonianSSM.hold(avg, prior)).mean()
    for _ in range(5):
        other = {"mean": avg["mean"] + 0.1 * torch.randn(1, 3, 8, generator=g)}
        assert kl(post, HamiltonianSSM.hold(other, prior)).mean() > best
    logits = torch.log_softmax(3 * torch.randn(6, 2, 5, generator=g), -1)
    rprior = {"deter": torch.zeros(6, 5), "logits": torch.zeros(6, 2, 5)}
    ravg = RSSM.average({"logits": logits})
    assert ravg["logits"].shape == (1, 2, 5) and torch.allclose(ravg["logits"].exp().sum(-1), torch.ones(1, 2))
    rbest = RSSM.kl({"logits": logits}, RSSM.hold(ravg, rprior)).mean()
    for _ in range(5):
        other = torch.log_softmax(ravg["logits"] + 0.3 * torch.randn(1, 2, 5, generator=g), -1)
        assert RSSM.kl({"logits": logits}, RSSM.hold({"logits": other}, rprior)).mean() > rbest


@pytest.mark.parametrize("vr,precision", [(0, "float32"), (1, "float32"), (1, "bfloat16")])
def test_checkpointed_backbone_is_the_same_function(vr, precision):
    """dreamsac.checkpoint_backbone recomputes the ResNet in backward: the world-model loss and
    every world-model gradient match the stored-activation run (also with the second encoder
    pass of L_vr and under bf16 autocast), and fewer tensors are saved for backward."""
    data = batch()
    results = []
    for flag in ("false", "true"):
        agent = make([f"dreamsac.checkpoint_backbone={flag}", f"model.loss_scales.vr={vr}",
                      f"precision={precision}"])
        assert agent.wm.encoder.backbone.checkpoint is (flag == "true")
        d = agent.to_torch(data)
        saved = []
        with agent.autocast():
            with torch.autograd.graph.saved_tensors_hooks(lambda t: saved.append(t.numel()) or t, lambda t: t):
                agent.wm.embed(d)
            torch.manual_seed(1)
            loss, _, _ = agent.wm.loss(d)
        params = [p for p in agent.wm.parameters() if p.requires_grad]
        grads = torch.autograd.grad(loss, params, allow_unused=True)
        results.append((loss.detach(), grads, sum(saved)))
    (l0, g0, s0), (l1, g1, s1) = results
    tol = dict(rtol=1e-4, atol=1e-6) if precision == "float32" else dict(rtol=2e-2, atol=1e-3)
    torch.testing.assert_close(l1, l0, **tol)
    for a, b in zip(g1, g0):
        assert (a is None) == (b is None)
        if a is not None:
            torch.testing.assert_close(a, b, **tol)
    assert s1 < 0.5 * s0, (s1, s0)


class NoiseViews(torch.nn.Module):
    """Stands in for ViewAugment: every call returns fresh uniform noise of the input's shape."""

    def forward(self, x):
        return torch.rand_like(x)


VR_STEPS = 100  # both L_vr tests train this long: the shortcut test, and its positive control


@pytest.mark.slow
@pytest.mark.parametrize("encoder", ["savi", "cnn"])
def test_view_loss_has_no_shortcut_around_the_pixels(encoder, monkeypatch):
    """L_vr on pairs of *independent* noise images (no shared pixels), each frame with its own
    prior seed and h_t as in training: only a shortcut could lower it below chance."""
    agent = make([f"dreamsac.encoder={encoder}", "dreamsac.vr_frames=16"], goal=True)
    wm = agent.wm
    monkeypatch.setattr(wm, "augment", NoiseViews())                 # the two "views" are unrelated
    params = [*wm.encoder.parameters(), *wm.vr_head.parameters()]
    opt = torch.optim.Adam(params, 1e-3)
    K, (B, T) = 16, (4, 8)
    chance = math.log(2 * K - 1)
    losses = []
    for step in range(VR_STEPS):
        data = agent.to_torch(batch(B, T, seed=step, goal=True))
        loss = wm.view_loss(data)
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(loss.item())
    assert min(losses[-10:]) > 0.8 * chance, (losses[:3], losses[-3:], chance)


def scenes(n, rng):
    """n distinct synthetic frames: two coloured 16x16 squares at random places on black."""
    img = np.zeros((n, 64, 64, 3), np.uint8)
    for i in range(n):
        for _ in range(2):
            x, y = rng.integers(0, 48, 2)
            img[i, y:y + 16, x:x + 16] = rng.integers(80, 256, 3)
    return img


@pytest.mark.slow
@pytest.mark.parametrize("encoder", ["savi", "cnn"])
def test_view_loss_learns_from_the_pixels(encoder):
    """The positive control of the shortcut test: with real augmented views of distinct
    frames, encoder and head lower L_vr well below chance in the same VR_STEPS steps. (60 steps
    were enough on the AMX machine; on an AMD one the SAVi encoder needed ~80, session 12.)"""
    agent = make([f"dreamsac.encoder={encoder}", "dreamsac.vr_frames=16"])
    wm = agent.wm
    opt = torch.optim.Adam([*wm.encoder.parameters(), *wm.vr_head.parameters()], 1e-3)
    rng = np.random.default_rng(0)
    losses = []
    for step in range(VR_STEPS):
        data = batch(4, 8, seed=step)
        data["image"] = scenes(32, rng).reshape(4, 8, 64, 64, 3)
        loss = wm.view_loss(agent.to_torch(data))
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(loss.item())
    assert np.mean(losses[-5:]) < 0.6 * math.log(2 * 16 - 1), losses[-5:]


def test_view_seed_is_the_first_frame_prior():
    """L_vr's views start from the same slots as the sequence pass's is_first steps: the learned
    initial slots z_0 (with the integrated first prior: tests/test_research.py)."""
    agent = make()
    assert torch.allclose(check_view_seed(agent)[0], agent.wm.dynamics.initial_z, atol=1e-6)


@pytest.mark.parametrize("method,explore,reward_free", [("dreamsac", "symmetry", True),
                                                        ("dreamerv3", "rnd", True),
                                                        ("dreamsac", "none", False)])
def test_pretraining_is_reward_free(method, explore, reward_free):
    """While pretraining, the task reward changes no gradient of any world-model parameter."""
    torch.manual_seed(0)
    agent = Agent({"image": (64, 64, 3)}, 2, load_config(["tiny"], [f"method={method}", f"explore.kind={explore}"]))
    data = batch()
    zero = {**data, "reward": np.zeros_like(data["reward"])}
    grads, metrics = wm_grads(agent, data)
    grads_zero, _ = wm_grads(agent, zero)
    assert "wm/reward_loss" in metrics                                  # still logged
    head = [k for k in grads if k.startswith("reward_head.")]
    if reward_free:
        for k in grads:
            assert torch.equal(grads[k], grads_zero[k]), k
        assert all(torch.count_nonzero(grads[k]) == 0 for k in head)
    else:  # the task run does learn from the reward
        assert any(not torch.equal(grads[k], grads_zero[k]) for k in head)


def test_symmetry_curiosity_is_paid_through_the_input_matrix_only():
    """On the world model's own imagined (sampled, noisy) states, the work term of r_sym is the
    energy the action puts in through g(q): with g's last layer zeroed no action earns anything,
    however noisy the states; with g scaled up tenfold the same actions earn about tenfold (the
    work is linear in g to first order in dt). A reward that read the prior's noise, or the
    sampled next state, would pay with g = 0."""
    agent = make(["explore.kind=symmetry"])
    ex = agent.explorer.stream
    d = agent.to_torch(batch())
    g_last = agent.wm.dynamics.input_matrix.net[-1]
    with torch.no_grad():
        post, _ = agent.wm.dynamics.observe(agent.wm.embed(d), d["action"], d["is_first"])
        start = {k: v.reshape(-1, *v.shape[2:]) for k, v in post.items()}
        H, N = 5, start["deter"].shape[0]
        rand = torch.rand(H, N, 2) * 2 - 1
        state, feats = start, [agent.wm.dynamics.feat(start)]
        for t in range(H):                            # sampled (noisy) imagined states
            state = agent.wm.dynamics.img_step(state, rand[t])
            feats.append(agent.wm.dynamics.feat(state))
        slots = slots_from_feat(torch.stack(feats), ex.deter, ex.num_slots).float()   # (H+1, N, S, 2D)
        work = lambda: ex.sym.action_work(slots[:-1], rand, ex.flow)                 # (H, N)
        w1 = work()
        g_last.weight.mul_(10.0), g_last.bias.mul_(10.0)
        w10 = work()
        g_last.weight.zero_(), g_last.bias.zero_()
        w0 = work()
    assert w1.mean() > 0 and w0.abs().max() == 0
    ratio = float(w10.mean() / w1.mean())
    assert 8.0 < ratio < 12.5, ratio


def test_vector_field_is_the_euler_steps_change():
    """dt * vector_field(Z) is exactly the explicit Euler step's change of Z with no action
    (Eq. 1); `step_change(Z, a)` is that change with the action, dt [dH/dp, -dH/dq + g(q) a], so
    the action adds dt g(q) a to p and nothing to q. (The quadratic kinetic energy's field,
    whose q half is p: tests/test_research.py.)"""
    from dreamsac.world_model.integrators import control_force

    agent = make()
    dyn = agent.wm.dynamics
    z, field = check_vector_field(dyn)
    assert not torch.allclose(field[..., :dyn.half], z[..., dyn.half:])       # the learned H: dq/dt is not p
    a = torch.rand(4, 2) * 2 - 1
    with torch.no_grad():
        free, driven = dyn.step_change(z, torch.zeros(4, 2)), dyn.step_change(z, a)
        force = control_force(dyn.input_matrix, z[..., :dyn.half], a)              # g(q) a: (B, N, D)
    assert torch.allclose(free, dyn.dt * field, atol=1e-6)
    assert torch.allclose(driven[..., :dyn.half], free[..., :dyn.half], atol=1e-6)
    assert torch.allclose(driven[..., dyn.half:] - free[..., dyn.half:], dyn.dt * force, atol=1e-6)
    assert (dyn.dt * force).abs().max() > 1e-6                                 # the check can fail


def test_first_step_prior_is_the_initial_slots_and_trains_no_dynamics():
    """An episode's first step has the prior N(z_0, Sigma_0) (the core's only first step), so
    its KL reaches the initial slots and Sigma_0 but not H or g(q), while the steps after it still
    train them. (With velocity momenta, and the integrated first prior of runs saved before it:
    tests/test_research.py.)"""
    agent = make()
    dyn = agent.wm.dynamics
    first, later, kl, prior, grad = first_step_grads(agent)
    assert sum(float(g.abs().sum()) for g in later) > 0
    assert sum(float(g.abs().sum()) for g in first) == 0
    assert torch.allclose(prior["mean"][:, 0], dyn.initial_z.expand_as(prior["mean"][:, 0]))
    assert torch.allclose(prior["std"][:, 0], (torch.nn.functional.softplus(dyn.first_std_raw) + dyn.prior_min_std)
                          .expand_as(prior["std"][:, 0]))
    assert all(float(g.abs().sum()) > 0 for g in grad(kl[:, 0].sum(), [dyn.initial_z, dyn.first_std_raw]))
