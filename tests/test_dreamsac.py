"""The DreamSAC world model inside the shared agent: shapes, gradient flow, slot identity."""

import math

import numpy as np
import pytest
import torch

from dreamsac.agent import Agent
from dreamsac.config import load_config, load_saved, save_config
from dreamsac.errors import ConfigError
from dreamsac.explore import slots_from_feat


pytestmark = pytest.mark.usefixtures("one_thread")


def batch(B=2, T=6, A=2, seed=0, goal=False):
    rng = np.random.default_rng(seed)
    data = {"image": rng.integers(0, 256, (B, T, 64, 64, 3), dtype=np.uint8),
            "action": rng.uniform(-1, 1, (B, T, A)).astype(np.float32),
            "reward": rng.normal(size=(B, T)).astype(np.float32),
            "is_first": np.zeros((B, T), bool), "is_terminal": np.zeros((B, T), bool)}
    data["is_first"][:, 0] = True
    if goal:
        data["goal"] = rng.normal(size=(B, T, 3)).astype(np.float32)
    return data


def make(overrides=(), goal=False):
    torch.manual_seed(0)
    space = {"image": (64, 64, 3), **({"goal": (3,)} if goal else {})}
    return Agent(space, 2, load_config(["tiny"], ["method=dreamsac", *overrides]))


@pytest.mark.parametrize("overrides", [[], ["dreamsac.encoder=cnn"], ["dreamsac.hamiltonian=mlp"],
                                       ["dreamsac.dynamics=mlp"], ["dreamsac.separable=true"],
                                       ["dreamsac.decoder_input=slots"]])
def test_one_update_shapes_and_gradient_flow(overrides):
    agent, data = make(overrides, goal=True), batch(goal=True)
    d = agent.to_torch(data)
    post, prior = agent.wm.dynamics.observe(agent.wm.embed(d), d["action"], d["is_first"])
    cfg = agent.cfg.dreamsac
    assert post["stoch"].shape == (2, 6, cfg.slots, 2 * cfg.coord_dim)
    assert prior["std"].shape == post["mean"].shape
    before = {k: v.clone() for k, v in agent.state_dict().items()}
    metrics = agent.train_step(data)
    assert all(np.isfinite(v) for v in metrics.values()), metrics
    after = agent.state_dict()
    moved = lambda prefix: any(not torch.equal(before[k], after[k]) for k in after if k.startswith(prefix))
    for prefix in ("wm.encoder", "wm.dynamics.gru", "wm.dynamics.prior_std_raw", "wm.decoder",
                   "wm.reward_head", "wm.vr_head", "ac.actor", "ac.critic"):
        assert moved(prefix), prefix
    assert metrics["wm/vr_loss"] > 0
    if "dreamsac.dynamics=mlp" in overrides:
        assert moved("wm.dynamics.mlp_dynamics")
    else:  # the dynamics loss reaches H and g through the Euler step (second-order graph)
        assert moved("wm.dynamics.hamiltonian") and moved("wm.dynamics.input_matrix")
        assert "dyn/abs_delta_h" in metrics and "dyn/energy_drift" in metrics


@pytest.mark.parametrize("decoder_input", ["full", "slots"])
def test_decoder_input_decides_whether_the_gru_reaches_the_image(decoder_input):
    """With decoder_input=slots the predicted frame is a function of Z alone: changing h
    leaves it unchanged, and the image loss sends no gradient into h; with full it does."""
    wm = make([f"dreamsac.decoder_input={decoder_input}"]).wm
    d = wm.dynamics
    state = d.img_step(d.initial(3), torch.zeros(3, 2), mode=True)
    deter = state["deter"].detach().requires_grad_(True)
    image = wm.decode({**state, "deter": deter})                         # (3, 64, 64, 3)
    assert image.shape == (3, 64, 64, 3)
    other = wm.decode({**state, "deter": torch.randn_like(deter)})
    grad, = torch.autograd.grad(image.square().sum(), deter, allow_unused=True)
    if decoder_input == "slots":
        assert torch.equal(image, other) and grad is None
    else:
        assert not torch.allclose(image, other) and grad.abs().sum() > 0


def test_prior_std_lr_gives_sigma_its_own_learning_rate():
    """Adam's first step moves each parameter by about its learning rate: Sigma_phi by
    dreamsac.prior_std_lr, every other world-model parameter by at most model.lr."""
    agent = make(["dreamsac.prior_std_lr=0.01", "model.lr=1e-4"])
    assert [g["lr"] for g in agent.wm_opt.param_groups] == [1e-4, 0.01]
    before = {n: p.detach().clone() for n, p in agent.wm.named_parameters()}
    post, _ = agent.world_model_step(agent.to_torch(batch()))
    assert post is not None
    for n, p in agent.wm.named_parameters():
        step = (p.detach() - before[n]).abs().max().item()
        if n == "dynamics.prior_std_raw":
            assert 0.009 < step < 0.011, step
        else:
            assert step < 1.1e-4, (n, step)
    assert len(make().wm_opt.param_groups) == 1                       # 0: one group at model.lr


def test_dynamics_lr_gives_h_and_g_their_own_learning_rate():
    """dreamsac.dynamics_lr: H_phi and g(q) move by about that rate in Adam's first step, and
    nothing else does; with the black-box dynamics its MLP is the group."""
    agent = make(["dreamsac.dynamics_lr=0.01", "dreamsac.prior_std_lr=0.003", "model.lr=1e-4"])
    assert [g["lr"] for g in agent.wm_opt.param_groups] == [1e-4, 0.003, 0.01]
    before = {n: p.detach().clone() for n, p in agent.wm.named_parameters()}
    post, _ = agent.world_model_step(agent.to_torch(batch()))
    assert post is not None
    steps = {n: (p.detach() - before[n]).abs().max().item() for n, p in agent.wm.named_parameters()}
    dynamics = [n for n in steps if n.startswith(("dynamics.hamiltonian.", "dynamics.input_matrix."))]
    assert dynamics and max(steps[n] for n in dynamics) > 0.009
    assert all(steps[n] < 0.011 for n in dynamics)
    assert all(steps[n] < 1.1e-4 for n in steps if n not in dynamics and n != "dynamics.prior_std_raw")
    mlp = make(["dreamsac.dynamics_lr=0.01", "dreamsac.dynamics=mlp"])
    assert len(mlp.wm_opt.param_groups[1]["params"]) == len(list(mlp.wm.dynamics.mlp_dynamics.parameters()))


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
    wm.loss(d)                                           # the whole world-model loss (overshooting off):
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


@pytest.mark.parametrize("prior_from", ["sample", "mean"])
def test_prior_from_picks_where_the_filters_integrator_starts(prior_from):
    """`dreamsac.prior_from`: the filter's prior mean is the training integrator applied to the
    previous posterior's sample (the paper's) or to its mean; the GRU reads the sample either way."""
    agent = make(["dreamsac.kinetic=quadratic", f"dreamsac.prior_from={prior_from}"])
    dyn = agent.wm.dynamics
    g = torch.Generator().manual_seed(0)
    mean = torch.randn(3, dyn.slots, dyn.zdim, generator=g)              # (B, N, Z)
    prev = {"deter": torch.randn(3, dyn.deter, generator=g), "mean": mean, "std": torch.full_like(mean, 0.3),
            "stoch": mean + 0.3 * torch.randn(mean.shape, generator=g)}
    action, embed = torch.rand(3, 2, generator=g) * 2 - 1, agent.wm.embed({k: torch.as_tensor(v) for k, v in
                                                                   batch(B=3, T=1).items()})[:, 0]
    with torch.no_grad():
        _, prior = dyn.obs_step(prev, action, embed, torch.zeros(3, dtype=torch.bool))
        start = prev["mean"] if prior_from == "mean" else prev["stoch"]
        other = prev["stoch"] if prior_from == "mean" else prev["mean"]
        from_sample = dyn.img_step(prev, action, integrator="euler")   # the GRU's input: always the sample
        assert torch.allclose(prior["mean"], dyn.step_mean(start, action, "euler"), atol=1e-5)
        assert not torch.allclose(prior["mean"], dyn.step_mean(other, action, "euler"), atol=1e-3)
        assert torch.allclose(prior["deter"], from_sample["deter"], atol=1e-6)
    with pytest.raises(ValueError, match="unknown dreamsac.prior_from 'mode'"):
        make(["dreamsac.prior_from=mode"])


VELOCITY = ["dreamsac.kinetic=quadratic", "dreamsac.momentum=velocity", "dreamsac.train_integrator=symplectic_euler",
            "dreamsac.imag_integrator=symplectic_euler", "dreamsac.dt=0.5"]


def test_velocity_momenta_are_the_last_displacement_and_the_kl_scores_q():
    """`dreamsac.momentum: velocity`: after a first step the filter's p_t is (q_t - q_{t-1}) / dt,
    for the posterior's mean and sample alike; the prior's p_{t+1} is (q_{t+1} - q_t) / dt, also
    for its sample; the KL reads q alone; the update trains the encoder and H; and the setting
    is refused, in one line, with a kinetic energy or integrator for which p would not be
    canonical."""
    agent = make(VELOCITY)
    dyn, wm = agent.wm.dynamics, agent.wm
    data = agent.to_torch(batch(B=2, T=6))
    data["is_first"][1, 3] = True                                       # an episode starts inside the window
    embed = wm.embed(data)
    post, prior = dyn.observe(embed, data["action"], data["is_first"])
    h, dt, first = dyn.half, dyn.dt, data["is_first"]
    for key in ("mean", "stoch"):
        q, p = post[key].split(h, -1)                                   # (B, T, N, D) each
        vel = (q[:, 1:] - q[:, :-1]) / dt
        assert torch.allclose(p[:, 1:][~first[:, 1:]], vel[~first[:, 1:]], atol=1e-5)
        assert not torch.allclose(p[first], torch.zeros_like(p[first]))  # the encoder's guess there
    with torch.no_grad():
        state = {k: v[:, 2] for k, v in post.items()}
        step = dyn.img_step(state, data["action"][:, 3])               # imagination's step, sampled
        for key in ("mean", "stoch"):
            q1, p1 = step[key].split(h, -1)
            assert torch.allclose(p1, (q1 - state["stoch"][..., :h]) / dt, atol=1e-5)
    one = {k: v[:, 1] for k, v in post.items()}
    other = {**one, "mean": torch.cat([one["mean"][..., :h], one["mean"][..., h:] + 3.0], -1)}
    shifted = {**one, "mean": one["mean"] + 3.0}
    ref = {k: v[:, 1] for k, v in prior.items()}
    assert torch.equal(dyn.kl(other, ref), dyn.kl(one, ref))          # p is not scored
    assert (dyn.kl(shifted, ref) > dyn.kl(one, ref) + 1.0).all()      # q is
    loss, _, _ = wm.loss(data)
    loss.backward()
    for module in (wm.encoder, dyn.hamiltonian):
        assert sum(w.grad.abs().sum() for w in module.parameters() if w.grad is not None) > 0
    for bad in (["dreamsac.momentum=velocity"], [*VELOCITY[1:], "dreamsac.kinetic=metric"],
                [*VELOCITY, "dreamsac.train_integrator=leapfrog"]):
        with pytest.raises(ValueError, match="dreamsac.momentum=velocity makes p_t the last step's velocity"):
            make(bad)
    with pytest.raises(ValueError, match="unknown dreamsac.momentum 'lagrangian'"):
        make(["dreamsac.momentum=lagrangian"])


def test_velocity_momenta_with_the_black_box_step_q_by_a_kick_that_may_depend_on_p():
    """`dynamics: mlp` with `momentum: velocity` (results/README.md 7q): the MLP gives the kick,
    p_{t+1} = p_t + dp(q_t, p_t, a_t), and q_{t+1} = q_t + dt p_{t+1}, so the prior's p is again its
    displacement; unlike H = |p|^2/2 + V(q), the kick depends on the velocity; the update trains it."""
    agent = make(["dreamsac.dynamics=mlp", "dreamsac.momentum=velocity", "dreamsac.dt=0.5"])
    dyn, wm = agent.wm.dynamics, agent.wm
    h, dt = dyn.half, dyn.dt
    z = torch.randn(3, dyn.initial_z.shape[0], dyn.zdim, requires_grad=True)
    a = torch.rand(3, wm.action_dim) * 2 - 1
    out = dyn.step_mean(z, a, dyn.train_integrator)
    q1, p1 = out.split(h, -1)
    assert torch.allclose(q1, z[..., :h] + dt * p1, atol=1e-6)
    kick = p1 - z[..., h:]
    grad_p = torch.autograd.grad(kick.sum(), z)[0][..., h:]
    assert grad_p.abs().sum() > 0                                      # a force that reads the velocity
    data = agent.to_torch(batch(B=2, T=6))
    post, _ = dyn.observe(wm.embed(data), data["action"], data["is_first"])
    q, p = post["mean"].split(h, -1)
    assert torch.allclose(p[:, 1:], (q[:, 1:] - q[:, :-1]) / dt, atol=1e-5)
    loss, _, _ = wm.loss(data)
    loss.backward()
    assert sum(w.grad.abs().sum() for w in dyn.mlp_dynamics.parameters() if w.grad is not None) > 0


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


@pytest.mark.parametrize("first_prior", ["initial", "step"])
def test_view_seed_is_the_first_frame_prior(first_prior):
    """L_vr's views start from the same slots as the sequence pass's is_first steps."""
    agent = make([f"dreamsac.first_prior={first_prior}"])
    wm = agent.wm
    d = agent.to_torch(batch(B=3, T=2))
    with torch.no_grad():
        mean, deter = wm.view_seed(3)
        _, prior = wm.dynamics.observe(wm.embed(d), d["action"], d["is_first"])
    assert torch.allclose(mean, prior["mean"][:, 0], atol=1e-6)
    assert torch.allclose(deter, prior["deter"][:, 0], atol=1e-6)
    assert torch.equal(mean[0], mean[2])                               # frame-independent


def _wm_grads(agent, data, seed=0):
    torch.manual_seed(seed)                         # same view crops, noise and L_vr frames
    loss, _, metrics = agent.wm.loss(agent.to_torch(data))
    agent.wm.zero_grad(set_to_none=True)
    loss.backward()
    return {k: (p.grad.clone() if p.grad is not None else torch.zeros_like(p))
            for k, p in agent.wm.named_parameters()}, metrics


@pytest.mark.parametrize("method,explore,reward_free", [("dreamsac", "symmetry", True),
                                                        ("dreamerv3", "rnd", True),
                                                        ("dreamsac", "none", False)])
def test_pretraining_is_reward_free(method, explore, reward_free):
    """While pretraining, the task reward changes no gradient of any world-model parameter."""
    torch.manual_seed(0)
    agent = Agent({"image": (64, 64, 3)}, 2, load_config(["tiny"], [f"method={method}", f"explore.kind={explore}"]))
    data = batch()
    zero = {**data, "reward": np.zeros_like(data["reward"])}
    grads, metrics = _wm_grads(agent, data)
    grads_zero, _ = _wm_grads(agent, zero)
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


ONLY_OVERSHOOT = [f"model.loss_scales.{k}=0" for k in ("image", "reward", "cont", "dyn", "rep", "vr")]


@pytest.mark.parametrize("method", ["dreamsac", "dreamerv3"])
def test_overshooting_alone_trains_the_dynamics(method):
    """With every other loss scaled to 0, the open-loop image loss (model.overshoot = K) still
    sends a gradient into the prior's dynamics (H_phi and g, or the RSSM's prior and GRU); with
    K = 0 nothing does. The gradient reaches them only through the K prior steps."""
    def grads(k):
        torch.manual_seed(0)
        agent = Agent({"image": (64, 64, 3)}, 2, load_config(["tiny"], [f"method={method}", f"model.overshoot={k}",
                                                                        *ONLY_OVERSHOOT]))
        g, metrics = _wm_grads(agent, batch(B=3, T=8))
        return g, metrics
    g, metrics = grads(3)
    dyn = [k for k in g if k.startswith(("dynamics.hamiltonian.", "dynamics.img_in.", "dynamics.gru"))]
    assert dyn and metrics["wm/overshoot_loss"] > 0
    assert any(torch.count_nonzero(g[k]) for k in dyn)
    g0, metrics0 = grads(0)
    assert "wm/overshoot_loss" not in metrics0 and all(torch.count_nonzero(v) == 0 for v in g0.values())


def test_overshooting_leaves_out_steps_past_an_episode_start():
    """Targets after an is_first in the window are not scored: with a new episode at every step
    there is nothing to predict and the loss is exactly 0; with one at the end it is not."""
    agent = make(["model.overshoot=3"])
    data = batch(B=2, T=6)
    d = agent.to_torch({**data, "is_first": np.ones((2, 6), bool)})
    post, _ = agent.wm.dynamics.observe(agent.wm.embed(d), d["action"], d["is_first"])
    assert agent.wm.overshoot_loss(post, d).item() == 0.0
    d = agent.to_torch(data)
    post, _ = agent.wm.dynamics.observe(agent.wm.embed(d), d["action"], d["is_first"])
    assert agent.wm.overshoot_loss(post, d).item() > 0.0


ONLY_LATENT_OVERSHOOT = [f"model.loss_scales.{k}=0" for k in ("image", "reward", "cont", "dyn", "rep", "vr")]


@pytest.mark.parametrize("method", ["dreamsac", "dreamerv3"])
def test_latent_overshooting_trains_the_prior_only(method):
    """With every other loss scaled to 0, latent overshooting (model.latent_overshoot = K)
    sends a gradient into the prior's dynamics (H_phi, or the RSSM's prior and GRU) and none
    into the encoder (start and targets are stopped) or the decoder; the HSSM's Sigma_phi
    gets none either (`open_loop_kl` holds it). With K = 0 nothing gets a gradient."""
    def grads(k):
        torch.manual_seed(0)
        agent = Agent({"image": (64, 64, 3)}, 2, load_config(
            ["tiny"], [f"method={method}", f"model.latent_overshoot={k}", *ONLY_LATENT_OVERSHOOT]))
        return _wm_grads(agent, batch(B=3, T=8))
    g, metrics = grads(3)
    assert metrics["wm/latent_overshoot_loss"] > 0
    dyn = [k for k in g if k.startswith(("dynamics.hamiltonian.", "dynamics.img_in.", "dynamics.gru"))]
    assert dyn and any(torch.count_nonzero(g[k]) for k in dyn)
    assert not any(torch.count_nonzero(v) for k, v in g.items() if k.startswith(("encoder.", "decoder.")))
    if method == "dreamsac":
        assert torch.count_nonzero(g["dynamics.prior_std_raw"]) == 0
    g0, metrics0 = grads(0)
    assert "wm/latent_overshoot_loss" not in metrics0 and all(torch.count_nonzero(v) == 0 for v in g0.values())


@pytest.mark.parametrize("method", ["dreamsac", "dreamerv3"])
def test_latent_overshooting_scores_the_window_it_rolls(method):
    """On posteriors that are the prior's own open loop (each state one mode step from the last
    with the recorded action a_{t-1} = action[:, t]), every window's prediction is its target,
    so the loss is 0. Targets one step late score above 0, and so (DreamerV3, whose prior reads
    the action from the start; DreamSAC's g(q) starts near 0) do actions one step late: an
    off-by-one between actions, predictions and targets fails one of them. No posterior state,
    start or target, gets a gradient. (DreamSAC with Δt 1 and the quadratic kinetic energy, so
    that its fresh prior moves the slots.)"""
    torch.manual_seed(0)
    extra = ["dreamsac.dt=1.0", "dreamsac.kinetic=quadratic"] if method == "dreamsac" else []
    agent = Agent({"image": (64, 64, 3)}, 2, load_config(["tiny"], [f"method={method}", "model.latent_overshoot=4",
                                                                    *extra]))
    d = agent.to_torch(batch(B=3, T=5))
    dyn = agent.wm.dynamics
    with torch.no_grad():
        post, _ = dyn.observe(agent.wm.embed(d), d["action"], d["is_first"])
        start = dyn.mode({k: v[:, 0] for k, v in post.items()})
        states = [start, *dyn.rollout(start, d["action"][:, 1:])]
        own = {k: torch.stack([s[k] for s in states], 1) for k in start}                # (B, T, ...)
        late = {k: torch.cat([v[:, :1], v[:, :-1]], 1) for k, v in own.items()}
        loss = agent.wm.latent_overshoot_loss
        assert loss(own, d).abs().item() < 1e-4
        assert loss(late, d).item() > 1e-2
        if method == "dreamerv3":
            assert loss(own, {**d, "action": torch.roll(d["action"], 1, dims=1)}).item() > 1e-2
    leaves = {k: v.clone().requires_grad_(v.is_floating_point()) for k, v in own.items()}
    noisy = {k: v + 0.1 * torch.randn_like(v) if v.requires_grad else v for k, v in leaves.items()}
    loss(noisy, d).backward()
    assert all(v.grad is None for v in leaves.values())


@pytest.mark.parametrize("starts", [0, 1, 3])
def test_overshoot_windows_draw_the_starts_asked_for(starts):
    """model.overshoot_starts = S: S distinct starts per sequence in [0, T - K) (0 = every one),
    each window's steps are its start + 1..K, and its rolled states begin one prior step after
    the start's posterior (so the loss's rows, steps and states line up)."""
    B, T, K = 3, 8, 4
    agent = make(["dreamsac.dt=1.0", "dreamsac.kinetic=quadratic", f"model.overshoot_starts={starts}"])
    d = agent.to_torch(batch(B=B, T=T))
    dyn = agent.wm.dynamics
    with torch.no_grad():
        post, _ = dyn.observe(agent.wm.embed(d), d["action"], d["is_first"])
        states, rows, steps, valid = agent.wm.overshoot_windows(post, d, K)
    S = starts or T - K
    assert len(states) == K and rows.shape == (B * S,) and steps.shape == valid.shape == (B * S, K)
    assert torch.equal(rows, torch.arange(B).repeat_interleave(S))
    t0 = steps[:, 0] - 1
    assert torch.equal(steps, t0[:, None] + torch.arange(1, K + 1))
    for b in range(B):  # distinct starts, all of them when S = 0
        mine = t0[rows == b]
        assert len(set(mine.tolist())) == S and mine.min() >= 0 and mine.max() < T - K
    with torch.no_grad():
        first = dyn.rollout({k: v[rows, t0] for k, v in post.items()}, d["action"][rows[:, None], steps[:, :1]])[0]
    assert torch.allclose(first["mean"], states[0]["mean"])
    with pytest.raises(ConfigError, match="model.overshoot_starts"):
        load_config(["tiny"], ["model.overshoot_starts=-1"])


@pytest.mark.parametrize("kinetic", ["learned", "quadratic"])
def test_vector_field_is_the_euler_steps_change(kinetic):
    """dt * vector_field(Z) is exactly the explicit Euler step's change of Z with no action
    (Eq. 1), and with the quadratic kinetic energy its q half is p itself."""
    agent = make([f"dreamsac.kinetic={kinetic}"])
    dyn = agent.wm.dynamics
    z = torch.randn(4, dyn.slots, dyn.zdim)                                   # (B, N, Z)
    with torch.no_grad():
        step = dyn.step_mean(z, torch.zeros(4, 2), "euler") - z
    field = dyn.vector_field(z)
    assert field.shape == z.shape and not field.requires_grad
    assert torch.allclose(dyn.dt * field, step, atol=1e-6)
    if kinetic == "quadratic":
        assert torch.allclose(field[..., :dyn.half], z[..., dyn.half:])


@pytest.mark.parametrize("momentum", [[], VELOCITY])
def test_first_step_prior_is_the_initial_slots_and_trains_no_dynamics(momentum, tmp_path):
    """`dreamsac.first_prior: initial` (the default): an episode's first step has the prior
    N(z_0, Sigma_0), so its KL reaches the initial slots and Sigma_0 but not H or g(q), while the
    steps after it still train them; `step` (runs saved before the option) integrates H from
    z_0 there, so the first step's KL trains H. A saved config without the key loads as `step`."""
    for first_prior in ("initial", "step"):
        agent = make([*momentum, f"dreamsac.first_prior={first_prior}"])
        dyn, wm = agent.wm.dynamics, agent.wm
        data = agent.to_torch(batch(B=2, T=6))
        post, prior = dyn.observe(wm.embed(data), data["action"], data["is_first"])
        kl = dyn.kl({k: v.detach() for k, v in post.items()}, prior)           # (B, T)
        dynamics = [*dyn.hamiltonian.parameters(), *dyn.input_matrix.parameters()]
        grad = lambda loss, params: [g for g in torch.autograd.grad(loss, params, retain_graph=True,
                                                                    allow_unused=True) if g is not None]
        first = grad(kl[:, 0].sum(), dynamics)
        later = grad(kl[:, 1:].sum(), dynamics)
        assert sum(float(g.abs().sum()) for g in later) > 0
        if first_prior == "initial":
            assert sum(float(g.abs().sum()) for g in first) == 0
            assert torch.allclose(prior["mean"][:, 0], dyn.initial_z.expand_as(prior["mean"][:, 0]))
            assert all(float(g.abs().sum()) > 0 for g in grad(kl[:, 0].sum(), [dyn.initial_z, dyn.first_std_raw]))
        else:
            assert sum(float(g.abs().sum()) for g in first) > 0
            assert not hasattr(dyn, "first_std_raw")
    with pytest.raises(ValueError, match="unknown dreamsac.first_prior 'zero'"):
        make(["dreamsac.first_prior=zero"])
    saved = tmp_path / "config.yaml"
    save_config(agent.cfg, saved)
    text = saved.read_text().replace("  first_prior: step\n", "")
    assert "first_prior" not in text
    saved.write_text(text)
    assert load_saved(saved).dreamsac.first_prior == "step"


@pytest.mark.parametrize("momentum", [[], VELOCITY])
def test_prior_noise_steps_the_kl_prior_from_moved_positions(momentum):
    """`dreamsac.prior_noise` sigma: in training the KLs' prior at every step after an episode's
    first is the training integrator from the previous posterior mean with q moved by sigma noise
    and p held; the filter's own prior (the corrector's input) is unchanged, in evaluation mode and
    at sigma 0 the KL prior is the filter's prior, and the moved start trains H and g."""
    agent = make([*momentum, "dreamsac.prior_from=mean", "dreamsac.prior_noise=0.3"])
    dyn, wm = agent.wm.dynamics, agent.wm
    data = batch(B=2, T=6)
    data["is_first"][1, 3] = True                                                # an episode starts inside a row
    d = agent.to_torch(data)
    post, prior = dyn.observe(wm.embed(d), d["action"], d["is_first"])
    wm.eval()
    assert dyn.kl_prior(post, prior, d["action"], d["is_first"]) is prior
    wm.train()
    torch.manual_seed(1)
    moved = dyn.kl_prior(post, prior, d["action"], d["is_first"])
    torch.manual_seed(1)
    q, p = post["mean"][:, :-1].float().split(dyn.half, -1)
    start = torch.cat([q + 0.3 * torch.randn_like(q), p], -1).flatten(0, 1)
    want = dyn.step_mean(start, d["action"][:, 1:].flatten(0, 1).clamp(-1, 1), dyn.train_integrator)
    want = want.reshape(2, 5, *want.shape[1:])
    kept = d["is_first"].clone()
    kept[:, 0] = True
    assert torch.equal(moved["mean"][kept], prior["mean"][kept])                # first steps: the filter's
    assert torch.allclose(moved["mean"][:, 1:][~kept[:, 1:]], want[~kept[:, 1:]], atol=1e-5)
    assert (moved["mean"][~kept] - prior["mean"][~kept]).abs().amax() > 1e-3
    assert torch.equal(moved["std"], prior["std"])
    kl = dyn.kl({k: v.detach() for k, v in post.items()}, moved)
    params = [*dyn.hamiltonian.parameters(), *dyn.input_matrix.parameters()]
    grads = torch.autograd.grad(kl.sum(), params, allow_unused=True)
    assert sum(float(g.abs().sum()) for g in grads if g is not None) > 0
    off = make([*momentum, "dreamsac.prior_from=mean"])
    off.wm.train()
    assert off.wm.dynamics.kl_prior(post, prior, d["action"], d["is_first"]) is prior
    with pytest.raises(ValueError, match="prior_noise"):
        make(["dreamsac.prior_noise=-0.1"])


def test_prior_noise_across_moves_q_only_across_each_states_velocity():
    """`dreamsac.prior_noise_dirs: across`: the KL prior's start is q + sigma eps with eps's
    component along the state's velocity p (over all slots together) removed, and the rest of
    the step as with `all`; it needs a quadratic kinetic energy, where p is the velocity."""
    agent = make([*VELOCITY, "dreamsac.prior_from=mean", "dreamsac.prior_noise=0.3",
                  "dreamsac.prior_noise_dirs=across"])
    dyn, wm = agent.wm.dynamics, agent.wm
    d = agent.to_torch(batch(B=2, T=6))
    post, prior = dyn.observe(wm.embed(d), d["action"], d["is_first"])
    wm.train()
    torch.manual_seed(1)
    moved = dyn.kl_prior(post, prior, d["action"], d["is_first"])
    torch.manual_seed(1)
    q, p = post["mean"][:, :-1].float().split(dyn.half, -1)                      # (B, T-1, N, D)
    eps = torch.randn_like(q)
    v = p.flatten(-2) / p.flatten(-2).norm(dim=-1, keepdim=True)
    cut = eps.flatten(-2) - (eps.flatten(-2) * v).sum(-1, keepdim=True) * v
    assert (cut * v).sum(-1).abs().max() < 1e-4 and (cut - eps.flatten(-2)).abs().max() > 1e-3
    start = torch.cat([q + 0.3 * cut.reshape(q.shape), p], -1).flatten(0, 1)
    want = dyn.step_mean(start, d["action"][:, 1:].flatten(0, 1).clamp(-1, 1), dyn.train_integrator)
    assert torch.allclose(moved["mean"][:, 1:], want.reshape(moved["mean"][:, 1:].shape), atol=1e-5)
    with pytest.raises(ValueError, match="unknown dreamsac.prior_noise_dirs 'along'"):
        make(["dreamsac.prior_noise_dirs=along"])
    with pytest.raises(ValueError, match="prior_noise_dirs=across.*kinetic=quadratic"):
        make(["dreamsac.prior_noise_dirs=across"])


def test_hill_loss_hinges_the_eigenvalues_of_vs_hessian_across_the_motion():
    """`model.loss_scales.hill` > 0: L_hill is the mean over sampled filtered states of
    sum_i relu(m - k_i), k_i the eigenvalues of dt^2 d2V/dq2 projected across the state's
    velocity p (p's own direction excluded); it trains H_phi and not the encoder, it is part of
    the world-model loss, and it needs the quadratic kinetic energy of DreamSAC."""
    agent = make([*VELOCITY, "model.loss_scales.hill=2", "dreamsac.hill_margin=0.05"])
    dyn, wm = agent.wm.dynamics, agent.wm
    d = agent.to_torch(batch(B=2, T=6))
    post, _ = dyn.observe(wm.embed(d), d["action"], d["is_first"])
    torch.manual_seed(3)
    loss = dyn.hill_loss(post, n=5)
    torch.manual_seed(3)
    z = post["mean"].detach().flatten(0, 1)
    z = z[torch.randperm(len(z))[:5]]
    want = []
    for zt in z:
        q, p = zt[:, :dyn.half], zt[:, dyn.half:]
        V = lambda x: dyn.hamiltonian.potential_energy(x.reshape(1, *q.shape)).sum()
        hess = dyn.dt ** 2 * torch.autograd.functional.hessian(V, q.flatten())         # (f, f)
        v = p.flatten() / p.flatten().norm()
        basis = torch.linalg.svd(torch.eye(len(v)) - torch.outer(v, v))[0][:, :-1]   # (f, f-1): across v
        eig = torch.linalg.eigvalsh(basis.T @ hess @ basis)
        want.append(torch.relu(0.05 - eig).sum())
    assert float(torch.stack(want).mean()) > 0
    assert torch.allclose(loss, torch.stack(want).mean(), rtol=1e-4, atol=1e-5)
    grads = torch.autograd.grad(loss, [*dyn.hamiltonian.parameters(), *wm.encoder.parameters()], allow_unused=True)
    n_h = len(list(dyn.hamiltonian.parameters()))
    assert sum(float(g.abs().sum()) for g in grads[:n_h] if g is not None) > 0
    assert all(g is None for g in grads[n_h:])
    dyn.hill_margin = -1e6
    assert float(dyn.hill_loss(post, n=5).detach()) == 0
    dyn.hill_margin = 0.05
    total, _, metrics = wm.loss(d)
    assert "wm/hill_loss" in metrics and float(metrics["wm/hill_loss"]) > 0
    assert "wm/hill_loss" not in make(VELOCITY).wm.loss(d)[2]
    for bad in (["model.loss_scales.hill=1"], ["method=dreamerv3", "model.loss_scales.hill=1"]):
        with pytest.raises(ValueError, match="loss_scales.hill"):
            make(bad)
