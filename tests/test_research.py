"""The research variants (dreamsac/research/, docs/research.md): each variant's behaviour, the
forms of H with a fixed or structured kinetic energy, and the machinery that names, checks,
composes and upgrades them (`research.variants`, `config.MOVED`, `config.upgrade_legacy`)."""

from __future__ import annotations

import ast
import inspect
import json
import re
from pathlib import Path

import numpy as np
import pytest
import torch
import yaml

from dreamsac.agent import Agent
from dreamsac.config import (CHOICES, MOVED, Config, load_config, load_saved, read_file, save_config,
                             upgrade_legacy)
from dreamsac.errors import ConfigError
from dreamsac.research import VARIANTS, build_world_model, selected
from dreamsac.research.dynamics import PriorNoise, across
from dreamsac.research.kinetic import (MetricLieHamiltonian, QuadraticLieHamiltonian, QuadraticMLPHamiltonian,
                                       ResidualLieHamiltonian, ResidualMLPHamiltonian, UnitMass)
from dreamsac.research.losses import Hill, LatentOvershoot, Overshoot
from dreamsac.research.registry import KINDS, variant
from dreamsac.world_model import InvariantHamiltonian, MLPHamiltonian, hamiltonian_grads, leapfrog_step
from dreamsac.world_model.hssm import HamiltonianSSM
from dreamsac.world_model.integrators import DT
from dreamsac.world_model.model import WorldModel
from worldmodel_checks import (batch, check_one_update, check_se3_invariant, check_vector_field, check_view_seed, f64, gen,
                               rel_close, slots,
                               first_step_grads, symplectic_defect, wm_grads)

pytestmark = pytest.mark.usefixtures("one_thread")

ROOT = Path(__file__).parents[1]
LEGACY = Path(__file__).parent / "data" / "legacy_run"
SPACE = {"image": (64, 64, 3)}


# ----------------------------------------------------------------------------- helpers
def cfg_of(variants=(), overrides=(), method="dreamsac"):
    """The tiny config with research.variants = variants."""
    return load_config(["tiny"], [f"method={method}", f"research.variants=[{','.join(variants)}]", *overrides])


def make(variants=(), overrides=(), goal=False, method="dreamsac"):
    torch.manual_seed(0)
    space = {**SPACE, **({"goal": (3,)} if goal else {})}
    return Agent(space, 2, cfg_of(variants, overrides, method))


def build(variants=(), overrides=(), method="dreamsac"):
    torch.manual_seed(0)
    return build_world_model(SPACE, 2, cfg_of(variants, overrides, method))


VELOCITY = ["velocity"]
VELOCITY_SET = ["dreamsac.imag_integrator=symplectic_euler", "dreamsac.dt=0.5"]
MOMENTA = {"learned": ([], []), "velocity": (VELOCITY, VELOCITY_SET)}


# ----------------------------------------------------------------------------- every variant trains
# each registered variant alone (hill needs a unit-mass H): one update of the whole agent
ONE_EACH = {name: [name] for name in VARIANTS} | {"hill": ["quadratic_kinetic", "hill"]}
ONE_EACH_SET = {"sysid": ["research.sysid.horizon=10"]}     # tiny's chunks are 16 steps


def test_every_registered_variant_is_exercised_and_has_its_config_subtree():
    """ONE_EACH covers every registered variant (a new one is tested by the next test), and the
    yaml's `research:` block is `variants` plus one subtree per registered variant, nothing else."""
    assert set(ONE_EACH) == set(VARIANTS)
    research = read_file()["defaults"]["research"]
    assert research["variants"] == [] and set(research) - {"variants"} == set(VARIANTS)
    bases = {"ssm": HamiltonianSSM, "world_model": WorldModel}
    for name, v in VARIANTS.items():
        assert v.name == name and v.kind in KINDS and v.cls.variant_name == name
        if v.kind in bases:
            assert issubclass(v.cls, bases[v.kind]), name
        else:
            term = v.cls(**research[name])
            assert callable(term) and term.scale >= 0 and hasattr(term, "check"), name


@pytest.mark.parametrize("name", sorted(ONE_EACH))
def test_one_update_shapes_and_gradient_flow_with_each_variant(name):
    variants = ONE_EACH[name]
    agent = make(variants, ONE_EACH_SET.get(name, ()), goal=True)
    assert type(agent.wm.dynamics).__name__.endswith(name) or VARIANTS[name].kind != "ssm"
    metrics, moved = check_one_update(agent, batch(goal=True))
    if agent.wm.dynamics.hamiltonian is None:  # the black box: no H, no g, no energy metrics
        assert moved("wm.dynamics.mlp_dynamics") and agent.wm.dynamics.input_matrix is None
        assert "dyn/abs_delta_h" not in metrics
    else:  # the dynamics loss reaches H and g through the training step (second-order graph)
        assert moved("wm.dynamics.hamiltonian") and moved("wm.dynamics.input_matrix")
        assert "dyn/abs_delta_h" in metrics and "dyn/energy_drift" in metrics
    for v in variants:
        if VARIANTS[v].kind == "loss":
            assert metrics[f"wm/{v}_loss"] > 0 or v == "hill"      # hill: 0 where V curves up by the margin
            assert f"wm/{v}_loss" in metrics


def test_a_loss_variant_enters_the_total_at_its_own_scale():
    """wm/loss is the sum of each term at its scale: the research terms at research.<name>.scale."""
    agent = make(["quadratic_kinetic", "hill", "latent_overshoot"],
                 ["research.hill.scale=2.5", "research.hill.margin=0.05", "research.latent_overshoot.steps=3",
                  "research.latent_overshoot.scale=0.7"])
    assert [(t.variant_name, t.scale) for t in agent.wm.extra_losses] == [("hill", 2.5), ("latent_overshoot", 0.7)]
    _, _, metrics = agent.wm.loss(agent.to_torch(batch(B=2, T=6)))
    scales = {**agent.cfg.model.loss_scales, "hill": 2.5, "latent_overshoot": 0.7}
    terms = {k[3:-5]: v for k, v in metrics.items() if k.startswith("wm/") and k.endswith("_loss") and k != "wm/loss"}
    assert {"hill", "latent_overshoot", "image", "dyn"} <= set(terms)
    assert float(terms["hill"]) > 0 and float(terms["latent_overshoot"]) > 0
    total = sum(scales[k] * v for k, v in terms.items())
    torch.testing.assert_close(metrics["wm/loss"], total, rtol=1e-5, atol=1e-6)
    wrong = sum((1.0 if k in ("hill", "latent_overshoot") else scales[k]) * v for k, v in terms.items())
    assert abs(float(wrong - metrics["wm/loss"])) > 1e-3                   # the check can fail


# ----------------------------------------------------------------------------- what the decoder reads
@pytest.mark.parametrize("variants", [[], ["slot_decoder"]], ids=["core", "slot_decoder"])
def test_slot_decoder_decides_whether_the_gru_reaches_the_image(variants):
    """With slot_decoder the predicted frame is a function of Z alone: changing h leaves it
    unchanged, and the image loss sends no gradient into h; the core decoder reads (h, Z)."""
    wm = make(variants).wm
    d = wm.dynamics
    state = d.img_step(d.initial(3), torch.zeros(3, 2), mode=True)
    deter = state["deter"].detach().requires_grad_(True)
    image = wm.decode({**state, "deter": deter})                         # (3, 64, 64, 3)
    assert image.shape == (3, 64, 64, 3)
    other = wm.decode({**state, "deter": torch.randn_like(deter)})
    grad, = torch.autograd.grad(image.square().sum(), deter, allow_unused=True)
    if variants:
        assert torch.equal(image, other) and grad is None
        assert wm.decoder_input_dim() == d.slots * d.zdim < d.feat_dim
    else:
        assert not torch.allclose(image, other) and grad.abs().sum() > 0
        assert wm.decoder_input_dim() == d.feat_dim


# ----------------------------------------------------------------------------- model.group_lr
def test_group_lr_prior_std_gives_sigma_its_own_learning_rate():
    """Adam's first step moves each parameter by about its learning rate: Sigma_phi by
    model.group_lr.prior_std, every other world-model parameter by at most model.lr."""
    agent = make(overrides=["model.group_lr.prior_std=0.01", "model.lr=1e-4"])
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


def test_group_lr_dynamics_gives_h_and_g_their_own_learning_rate():
    """model.group_lr.dynamics: H_phi and g(q) move by about that rate in Adam's first step, and
    nothing else does; with the black-box dynamics its MLP is the group, and with DreamerV3 the
    RSSM prior's (the "dynamics" adaptation group)."""
    agent = make(overrides=["model.group_lr.dynamics=0.01", "model.group_lr.prior_std=0.003", "model.lr=1e-4"])
    assert [g["lr"] for g in agent.wm_opt.param_groups] == [1e-4, 0.003, 0.01]
    before = {n: p.detach().clone() for n, p in agent.wm.named_parameters()}
    post, _ = agent.world_model_step(agent.to_torch(batch()))
    assert post is not None
    steps = {n: (p.detach() - before[n]).abs().max().item() for n, p in agent.wm.named_parameters()}
    dynamics = [n for n in steps if n.startswith(("dynamics.hamiltonian.", "dynamics.input_matrix."))]
    assert dynamics and max(steps[n] for n in dynamics) > 0.009
    assert all(steps[n] < 0.011 for n in dynamics)
    assert all(steps[n] < 1.1e-4 for n in steps if n not in dynamics and n != "dynamics.prior_std_raw")
    mlp = make(["black_box"], ["model.group_lr.dynamics=0.01"])
    assert len(mlp.wm_opt.param_groups[1]["params"]) == len(list(mlp.wm.dynamics.mlp_dynamics.parameters()))
    v3 = make(overrides=["model.group_lr.dynamics=0.01"], method="dreamerv3")
    own = {id(p) for p in v3.wm_opt.param_groups[1]["params"]}
    names = [n for n, p in v3.wm.named_parameters() if id(p) in own]
    assert names and all(n.startswith(("dynamics.img_in.", "dynamics.prior_net.")) for n in names)
    assert v3.wm_opt.param_groups[1]["lr"] == 0.01


# ----------------------------------------------------------------------------- mean_start
@pytest.mark.parametrize("variants", [["quadratic_kinetic"], ["quadratic_kinetic", "mean_start"]],
                         ids=["sample", "mean_start"])
def test_mean_start_picks_where_the_filters_integrator_starts(variants):
    """The filter's prior mean is the training integrator applied to the previous posterior's
    sample (the paper's) or, with mean_start, to its mean; the GRU reads the sample either way."""
    mean_start = "mean_start" in variants
    agent = make(variants)
    dyn = agent.wm.dynamics
    g = torch.Generator().manual_seed(0)
    mean = torch.randn(3, dyn.slots, dyn.zdim, generator=g)              # (B, N, Z)
    prev = {"deter": torch.randn(3, dyn.deter, generator=g), "mean": mean, "std": torch.full_like(mean, 0.3),
            "stoch": mean + 0.3 * torch.randn(mean.shape, generator=g)}
    action, embed = torch.rand(3, 2, generator=g) * 2 - 1, agent.wm.embed({k: torch.as_tensor(v) for k, v in
                                                                   batch(B=3, T=1).items()})[:, 0]
    with torch.no_grad():
        _, prior = dyn.obs_step(prev, action, embed, torch.zeros(3, dtype=torch.bool))
        start = prev["mean"] if mean_start else prev["stoch"]
        other = prev["stoch"] if mean_start else prev["mean"]
        from_sample = dyn.img_step(prev, action, integrator="euler")   # the GRU's input: always the sample
        assert torch.allclose(prior["mean"], dyn.step_mean(start, action, "euler"), atol=1e-5)
        assert not torch.allclose(prior["mean"], dyn.step_mean(other, action, "euler"), atol=1e-3)
        assert torch.allclose(prior["deter"], from_sample["deter"], atol=1e-6)


# ----------------------------------------------------------------------------- velocity momenta
def test_velocity_momenta_are_the_last_displacement_and_the_kl_scores_q():
    """`velocity`: after a first step the filter's p_t is (q_t - q_{t-1}) / dt, for the
    posterior's mean and sample alike; the prior's p_{t+1} is (q_{t+1} - q_t) / dt, also for its
    sample; the KL reads q alone; the update trains the encoder and H."""
    agent = make(VELOCITY, VELOCITY_SET)
    dyn, wm = agent.wm.dynamics, agent.wm
    data = agent.to_torch(batch(B=2, T=6))
    data["is_first"][1, 3] = True                                       # an episode starts inside the window
    embed = wm.embed(data)
    post, prior = dyn.observe(embed, data["action"], data["is_first"])
    h, dt, first = dyn.half, dyn.dt, data["is_first"]
    assert dt == 0.5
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


@pytest.mark.parametrize("overrides", [[], ["dreamsac.train_integrator=leapfrog"], ["dreamsac.hamiltonian=mlp"]],
                         ids=["default", "leapfrog-asked", "mlp-h"])
def test_velocity_brings_the_unit_mass_and_symplectic_euler_in_training(overrides):
    """For p_t = (q_t - q_{t-1}) / dt to be the canonical momentum, H must be |p|^2/2 + V(q) and the
    training step momentum first: the variant makes both itself, whatever dreamsac.train_integrator
    says (with either H class); imagination keeps dreamsac.imag_integrator."""
    dyn = build(VELOCITY, overrides).dynamics
    assert dyn.train_integrator == "symplectic_euler" and dyn.imag_integrator == "leapfrog"
    assert isinstance(dyn.hamiltonian, UnitMass)
    assert isinstance(dyn.hamiltonian, QuadraticMLPHamiltonian if overrides[-1:] == ["dreamsac.hamiltonian=mlp"]
                      else QuadraticLieHamiltonian)
    assert build([], overrides).dynamics.train_integrator == ("leapfrog" if "leapfrog" in str(overrides) else "euler")


@pytest.mark.parametrize("variants", [["velocity", "metric_kinetic"], ["metric_kinetic", "velocity"],
                                      ["velocity", "residual_kinetic"], ["velocity", "black_box"],
                                      ["quadratic_kinetic", "metric_kinetic"],
                                      ["residual_kinetic", "quadratic_kinetic"]], ids="+".join)
def test_variants_that_each_set_the_form_of_h_are_refused_together(variants):
    """Two variants that each decide H (a kinetic form, velocity's unit mass, the black box) do
    not combine: one would silently win (velocity's p is canonical only with H = |p|^2/2 + V(q),
    the refusal of `dreamsac.momentum=velocity` with `dreamsac.kinetic=metric` before the move)."""
    with pytest.raises(ConfigError):
        build(variants)


def test_velocity_momenta_with_the_black_box_step_q_by_a_kick_that_may_depend_on_p():
    """`black_box_velocity` (results notebook 7q): the MLP gives the kick,
    p_{t+1} = p_t + dp(q_t, p_t, a_t), and q_{t+1} = q_t + dt p_{t+1}, so the prior's p is again its
    displacement; unlike H = |p|^2/2 + V(q), the kick depends on the velocity; the update trains it."""
    agent = make(["black_box_velocity"], ["dreamsac.dt=0.5"])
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


def test_the_black_box_has_no_euler_step_and_its_dynamics_group_is_the_mlp():
    dyn = build(["black_box"]).dynamics
    assert dyn.hamiltonian is None and dyn.input_matrix is None and dyn.fp32_modules() == ()
    assert dyn.param_groups()["dynamics"] == ("mlp_dynamics.",)
    z = torch.randn(2, dyn.slots, dyn.zdim)
    with pytest.raises(NotImplementedError, match="black-box"):
        dyn.step_change(z, torch.zeros(2, 2))
    with torch.no_grad():                                              # mu = Z + MLP(Z, a), whatever the integrator
        out = dyn.step_mean(z, torch.zeros(2, 2), "leapfrog")
        assert torch.equal(out, dyn.step_mean(z, torch.zeros(2, 2), "euler")) and not torch.allclose(out, z)
    assert dyn.energy_metrics({}, None) == {}


# ----------------------------------------------------------------------------- the first step's prior
@pytest.mark.parametrize("variants,overrides", [(VELOCITY, VELOCITY_SET), (["integrated_first_prior"], []),
                                                ([*VELOCITY, "integrated_first_prior"], VELOCITY_SET)],
                         ids=["velocity", "integrated", "velocity-integrated"])
def test_the_first_step_prior_with_velocity_momenta_and_integrated(variants, overrides):
    """The core's first-step prior N(z_0, Sigma_0) (tests/test_dreamsac.py) holds with velocity
    momenta too: its KL reaches the initial slots and Sigma_0 but not H or g(q). With
    integrated_first_prior (runs saved before the learned first step) H is integrated from z_0
    there, so the first step's KL trains H, and Sigma_0 does not exist; the steps after it train
    H in every case."""
    agent = make(variants, overrides)
    dyn = agent.wm.dynamics
    first, later, kl, prior, grad = first_step_grads(agent)
    assert sum(float(g.abs().sum()) for g in later) > 0
    if "integrated_first_prior" not in variants:
        assert sum(float(g.abs().sum()) for g in first) == 0
        assert torch.allclose(prior["mean"][:, 0], dyn.initial_z.expand_as(prior["mean"][:, 0]))
        assert all(float(g.abs().sum()) > 0 for g in grad(kl[:, 0].sum(), [dyn.initial_z, dyn.first_std_raw]))
    else:
        assert sum(float(g.abs().sum()) for g in first) > 0
        assert not hasattr(dyn, "first_std_raw")
        assert "dynamics.first_std_raw" not in agent.wm.state_dict()


def test_view_seed_is_the_first_frame_prior_with_the_integrated_first_step():
    """As the core's (tests/test_dreamsac.py), but the seed is H's step from z_0, not z_0 itself."""
    agent = make(["integrated_first_prior"])
    assert not torch.allclose(check_view_seed(agent)[0], agent.wm.dynamics.initial_z, atol=1e-6)


def test_a_config_saved_before_first_prior_loads_with_the_integrated_first_prior(tmp_path):
    """A saved config of before the research section with no `dreamsac.first_prior` ran its first
    step through H: it loads with integrated_first_prior (and its model has no Sigma_0); with
    `first_prior: step` too, and with `initial` not. A config saved today is read as it is."""
    text = (LEGACY / "config.yaml").read_text()
    assert "  first_prior: initial\n" in text
    cases = {"absent": text.replace("  first_prior: initial\n", ""),
             "step": text.replace("  first_prior: initial\n", "  first_prior: step\n"), "initial": text}
    for name, body in cases.items():
        (tmp_path / f"{name}.yaml").write_text(body)
        variants = load_saved(tmp_path / f"{name}.yaml").research.variants
        assert ("integrated_first_prior" in variants) == (name != "initial"), (name, variants)
    cfg = load_saved(tmp_path / "absent.yaml")
    assert cfg.research.variants == ["velocity", "mean_start", "integrated_first_prior", "prior_noise", "slot_decoder",
                                     "latent_overshoot"]
    stored = json.loads((LEGACY / "model.json").read_text())["wm_state_dict"]
    keys = set(build_world_model(SPACE, 1, cfg).state_dict())
    assert set(stored) - keys == {"dynamics.first_std_raw"} and keys <= set(stored)
    today = cfg_of(VELOCITY)
    save_config(today, tmp_path / "today.yaml")
    assert "first_prior" not in read_file(tmp_path / "today.yaml")["dreamsac"]
    assert load_saved(tmp_path / "today.yaml").research.variants == ["velocity"]


# ----------------------------------------------------------------------------- prior_noise
@pytest.mark.parametrize("momentum", list(MOMENTA))
def test_prior_noise_steps_the_kl_prior_from_moved_positions(momentum):
    """`prior_noise` sigma: in training the KLs' prior at every step after an episode's first is
    the training integrator from the previous posterior mean (mean_start) with q moved by sigma
    noise and p held; the filter's own prior (the corrector's input) is unchanged, in evaluation
    mode, at sigma 0 and without the variant the KL prior is the filter's prior, and the moved
    start trains H and g."""
    mv, mo = MOMENTA[momentum]
    agent = make([*mv, "mean_start", "prior_noise"], [*mo, "research.prior_noise.sigma=0.3"])
    dyn, wm = agent.wm.dynamics, agent.wm
    assert (dyn.sigma, dyn.dirs) == (0.3, "all")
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
    for off in (make([*mv, "mean_start"], mo), make([*mv, "mean_start", "prior_noise"],
                                                    [*mo, "research.prior_noise.sigma=0"])):
        off.wm.train()
        assert off.wm.dynamics.kl_prior(post, prior, d["action"], d["is_first"]) is prior
    with pytest.raises(ConfigError, match="research.prior_noise.sigma"):
        cfg_of(["prior_noise"], ["research.prior_noise.sigma=-0.1"])


def test_prior_noise_across_moves_q_only_across_each_states_velocity():
    """`research.prior_noise.dirs: across`: the KL prior's start is q + sigma eps with eps's
    component along the state's velocity p (over all slots together) removed, and the rest of
    the step as with `all`; it needs a unit-mass H, where p is the velocity."""
    agent = make([*VELOCITY, "mean_start", "prior_noise"],
                 [*VELOCITY_SET, "research.prior_noise.sigma=0.3", "research.prior_noise.dirs=across"])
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
    with pytest.raises(ConfigError, match=r"'research.prior_noise.dirs' must be one of all, across, got 'along'"):
        cfg_of(["prior_noise"], ["research.prior_noise.dirs=along"])
    bad = cfg_of(["prior_noise"])
    bad.research.prior_noise["dirs"] = "along"                                   # past the config's check
    with pytest.raises(ConfigError, match="unknown research.prior_noise.dirs 'along'"):
        build_world_model(SPACE, 2, bad)
    with pytest.raises(ConfigError, match="dirs=across.*quadratic_kinetic"):
        build(["prior_noise"], ["research.prior_noise.dirs=across"])
    for unit_mass in (["quadratic_kinetic", "prior_noise"], ["prior_noise", "quadratic_kinetic"]):
        assert build(unit_mass, ["research.prior_noise.dirs=across"]).dynamics.dirs == "across"


def test_across_removes_the_component_along_the_velocity_and_keeps_eps_at_rest():
    g = torch.Generator().manual_seed(0)
    eps, v = torch.randn(2, 5, 3, 4, generator=g).unbind(0)                      # (B, N, D) each
    out = across(eps, v)
    unit = v.flatten(-2) / v.flatten(-2).norm(dim=-1, keepdim=True)
    assert (out.flatten(-2) * unit).sum(-1).abs().max() < 1e-5
    along = eps - out                                                            # a multiple of v per state
    torch.testing.assert_close(along.flatten(-2), (eps.flatten(-2) * unit).sum(-1, keepdim=True) * unit)
    assert torch.equal(across(eps, torch.zeros_like(v)), eps)                    # v = 0: nothing to remove


def test_prior_noise_dirs_choices_are_the_variants():
    assert tuple(CHOICES["research.prior_noise.dirs"]) == tuple(PriorNoise.DIRS)


# ----------------------------------------------------------------------------- hill
def test_hill_loss_hinges_the_eigenvalues_of_vs_hessian_across_the_motion():
    """`hill`: L_hill is the mean over sampled filtered states of sum_i relu(m - k_i), k_i the
    eigenvalues of dt^2 d2V/dq2 projected across the state's velocity p (p's own direction
    excluded); it trains H_phi and not the encoder, it is part of the world-model loss, and it
    needs a unit-mass H of DreamSAC."""
    agent = make(VELOCITY, [*VELOCITY_SET, "research.hill.margin=0.05"])
    agent_hill = make([*VELOCITY, "hill"], [*VELOCITY_SET, "research.hill.scale=2", "research.hill.margin=0.05"])
    dyn, wm = agent.wm.dynamics, agent.wm
    d = agent.to_torch(batch(B=2, T=6))
    post, _ = dyn.observe(wm.embed(d), d["action"], d["is_first"])
    term = Hill(margin=0.05, states=5)
    torch.manual_seed(3)
    loss = term(wm, post, d)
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
    assert float(Hill(margin=-1e6, states=5)(wm, post, d).detach()) == 0
    hill = agent_hill.wm.extra_losses
    assert [(type(t), t.margin, t.scale, t.n) for t in hill] == [(Hill, 0.05, 2.0, 32)]
    _, _, metrics = agent_hill.wm.loss(d)
    assert "wm/hill_loss" in metrics and float(metrics["wm/hill_loss"]) > 0
    assert "wm/hill_loss" not in wm.loss(d)[2]
    for bad in ([["hill"], "dreamsac"], [["hill"], "dreamerv3"], [["black_box", "hill"], "dreamsac"]):
        with pytest.raises(ConfigError, match="research variant 'hill'.*quadratic_kinetic"):
            build(bad[0], method=bad[1])


# ----------------------------------------------------------------------------- overshooting
ONLY_OVERSHOOT = [f"model.loss_scales.{k}=0" for k in ("image", "reward", "cont", "dyn", "rep", "vr")]


@pytest.mark.parametrize("method", ["dreamsac", "dreamerv3"])
def test_overshooting_alone_trains_the_dynamics(method):
    """With every other loss scaled to 0, the open-loop image loss (`overshoot`, K steps) still
    sends a gradient into the prior's dynamics (H_phi and g, or the RSSM's prior and GRU);
    without it nothing does. The gradient reaches them only through the K prior steps."""
    def grads(variants):
        agent = make(variants, ["research.overshoot.steps=3", *ONLY_OVERSHOOT], method=method)
        return wm_grads(agent, batch(B=3, T=8))
    g, metrics = grads(["overshoot"])
    dyn = [k for k in g if k.startswith(("dynamics.hamiltonian.", "dynamics.img_in.", "dynamics.gru"))]
    assert dyn and metrics["wm/overshoot_loss"] > 0
    assert any(torch.count_nonzero(g[k]) for k in dyn)
    g0, metrics0 = grads([])
    assert "wm/overshoot_loss" not in metrics0 and all(torch.count_nonzero(v) == 0 for v in g0.values())


def test_overshooting_leaves_out_steps_past_an_episode_start():
    """Targets after an is_first in the window are not scored: with a new episode at every step
    there is nothing to predict and the loss is exactly 0; with one at the start only it is not."""
    agent = make(["overshoot"], ["research.overshoot.steps=3"])
    (term,) = agent.wm.extra_losses
    assert isinstance(term, Overshoot) and (term.steps, term.starts) == (3, 1)
    data = batch(B=2, T=6)
    d = agent.to_torch({**data, "is_first": np.ones((2, 6), bool)})
    post, _ = agent.wm.dynamics.observe(agent.wm.embed(d), d["action"], d["is_first"])
    assert term(agent.wm, post, d).item() == 0.0
    d = agent.to_torch(data)
    post, _ = agent.wm.dynamics.observe(agent.wm.embed(d), d["action"], d["is_first"])
    assert term(agent.wm, post, d).item() > 0.0


ONLY_LATENT_OVERSHOOT = [f"model.loss_scales.{k}=0" for k in ("image", "reward", "cont", "dyn", "rep", "vr")]


@pytest.mark.parametrize("method", ["dreamsac", "dreamerv3"])
def test_latent_overshooting_trains_the_prior_only(method):
    """With every other loss scaled to 0, latent overshooting (`latent_overshoot`, K steps) sends
    a gradient into the prior's dynamics (H_phi, or the RSSM's prior and GRU) and none into the
    encoder (start and targets are stopped) or the decoder; the HSSM's Sigma_phi gets none either
    (`open_loop_kl` holds it). Without it nothing gets a gradient."""
    def grads(variants):
        agent = make(variants, ["research.latent_overshoot.steps=3", *ONLY_LATENT_OVERSHOOT], method=method)
        return wm_grads(agent, batch(B=3, T=8))
    g, metrics = grads(["latent_overshoot"])
    assert metrics["wm/latent_overshoot_loss"] > 0
    dyn = [k for k in g if k.startswith(("dynamics.hamiltonian.", "dynamics.img_in.", "dynamics.gru"))]
    assert dyn and any(torch.count_nonzero(g[k]) for k in dyn)
    assert not any(torch.count_nonzero(v) for k, v in g.items() if k.startswith(("encoder.", "decoder.")))
    if method == "dreamsac":
        assert torch.count_nonzero(g["dynamics.prior_std_raw"]) == 0
    g0, metrics0 = grads([])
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
    variants, extra = ((["quadratic_kinetic", "latent_overshoot"], ["dreamsac.dt=1.0"]) if method == "dreamsac"
                       else (["latent_overshoot"], []))
    agent = make(variants, ["research.latent_overshoot.steps=4", *extra], method=method)
    (term,) = agent.wm.extra_losses
    assert isinstance(term, LatentOvershoot) and term.steps == 4
    d = agent.to_torch(batch(B=3, T=5))
    dyn = agent.wm.dynamics
    with torch.no_grad():
        post, _ = dyn.observe(agent.wm.embed(d), d["action"], d["is_first"])
        start = dyn.mode({k: v[:, 0] for k, v in post.items()})
        states = [start, *dyn.rollout(start, d["action"][:, 1:])]
        own = {k: torch.stack([s[k] for s in states], 1) for k in start}                # (B, T, ...)
        late = {k: torch.cat([v[:, :1], v[:, :-1]], 1) for k, v in own.items()}
        loss = lambda post_, batch_: term(agent.wm, post_, batch_)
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
    """research.overshoot.starts = S: S distinct starts per sequence in [0, T - K) (0 = every one),
    each window's steps are its start + 1..K, and its rolled states begin one prior step after
    the start's posterior (so the loss's rows, steps and states line up)."""
    B, T, K = 3, 8, 4
    agent = make(["quadratic_kinetic", "overshoot"],
                 ["dreamsac.dt=1.0", f"research.overshoot.steps={K}", f"research.overshoot.starts={starts}"])
    (term,) = agent.wm.extra_losses
    d = agent.to_torch(batch(B=B, T=T))
    dyn = agent.wm.dynamics
    with torch.no_grad():
        post, _ = dyn.observe(agent.wm.embed(d), d["action"], d["is_first"])
        states, rows, steps, valid = term.windows(agent.wm, post, d)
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
    for name in ("overshoot", "latent_overshoot"):
        with pytest.raises(ConfigError, match=f"research.{name}.starts"):
            cfg_of([name], [f"research.{name}.starts=-1"])
        with pytest.raises(ConfigError, match=f"research.{name}.steps"):
            cfg_of([name], [f"research.{name}.steps=0"])
    for cls in (Overshoot, LatentOvershoot):
        with pytest.raises(ConfigError, match=f"research.{cls.variant_name}: steps must be >= 1"):
            cls(steps=0)
        with pytest.raises(ConfigError, match=f"research.{cls.variant_name}: steps must be >= 1 and starts >= 0"):
            cls(starts=-1)


# ----------------------------------------------------------------------------- the vector field
def test_vector_field_of_the_quadratic_kinetic_energy_moves_q_by_p():
    """dt * vector_field(Z) is the explicit Euler step's change of Z with no action, and with the
    quadratic kinetic energy its q half is p itself (the core case is in tests/test_dreamsac.py)."""
    dyn = make(["quadratic_kinetic"]).wm.dynamics
    z, field = check_vector_field(dyn)
    assert torch.allclose(field[..., :dyn.half], z[..., dyn.half:])


# ----------------------------------------------------------------------------- forms of H (kinetic)
def perturb_metric(model: MetricLieHamiltonian, seed: int = 0, scale: float = 0.05) -> None:
    """Give a metric H a non-trivial L_i(q) (it starts at the identity)."""
    with torch.no_grad():
        model.metric.weight.copy_(scale * torch.randn(model.metric.weight.shape, generator=gen(seed), dtype=f64))


KINETIC_FORMS = {"quadratic-kinetic": QuadraticLieHamiltonian, "residual-kinetic": ResidualLieHamiltonian,
                 "metric-kinetic": MetricLieHamiltonian}


@pytest.mark.parametrize("name", list(KINETIC_FORMS))
def test_kinetic_forms_of_the_lie_h_are_se3_and_permutation_invariant(name):
    """As tests/test_hamiltonian.py's invariance test of the core H, for the research forms."""
    torch.manual_seed(0)
    model = KINETIC_FORMS[name](num_slots=3, layers=1, heads=2, width=32).double()
    if isinstance(model, MetricLieHamiltonian):
        perturb_metric(model)
    check_se3_invariant(model, 3)


@pytest.mark.parametrize("variants,hamiltonian,cls", [
    (["quadratic_kinetic"], "lie", QuadraticLieHamiltonian), (["quadratic_kinetic"], "mlp", QuadraticMLPHamiltonian),
    (["residual_kinetic"], "lie", ResidualLieHamiltonian), (["residual_kinetic"], "mlp", ResidualMLPHamiltonian),
    (["metric_kinetic"], "lie", MetricLieHamiltonian), ([], "lie", InvariantHamiltonian), ([], "mlp", MLPHamiltonian)])
def test_each_kinetic_variant_builds_its_form_of_h(variants, hamiltonian, cls):
    h = build(variants, [f"dreamsac.hamiltonian={hamiltonian}"]).dynamics.hamiltonian
    assert type(h) is cls
    assert isinstance(h, UnitMass) == (variants == ["quadratic_kinetic"])


def test_metric_kinetic_reads_its_bound_and_refuses_what_it_cannot_build():
    assert build(["metric_kinetic"], ["research.metric_kinetic.metric_bound=0.3"]).dynamics.hamiltonian.metric_bound == 0.3
    assert build(["metric_kinetic"]).dynamics.hamiltonian.metric_bound == 0.5         # the yaml's default
    with pytest.raises(ConfigError, match=r"dreamsac.hamiltonian 'mlp'.*lie"):        # a mass per slot: Lie H only
        build(["metric_kinetic"], ["dreamsac.hamiltonian=mlp"])
    for name in ("metric_kinetic", "residual_kinetic"):
        with pytest.raises(ConfigError, match="separable"):
            build([name], ["dreamsac.separable=true"])
    with pytest.raises(ConfigError, match=r"'research.metric_kinetic.metric_bound' must be in \[0, 1\)"):
        cfg_of(["metric_kinetic"], ["research.metric_kinetic.metric_bound=1.0"])


@pytest.mark.parametrize("kind", ["lie", "mlp"])
def test_quadratic_kinetic_makes_momentum_the_velocity(kind):
    """QuadraticLie/MLPHamiltonian: H = |p|^2 / 2 + V(q), so dH/dp = p exactly, whatever V is; V
    is learned (dH/dq depends on q and on the parameters), and the leapfrog step is symplectic."""
    torch.manual_seed(4)
    if kind == "lie":
        model = QuadraticLieHamiltonian(num_slots=3, dim=16, layers=1, heads=2, width=16)
    else:
        model = QuadraticMLPHamiltonian(num_slots=3, dim=16, width=16, layers=1)
    model = model.double()
    assert isinstance(model, UnitMass) and model.separable
    q, p = slots(2, 3, dim=16, seed=21)
    dh_dq, dh_dp = hamiltonian_grads(model, q, p)
    torch.testing.assert_close(dh_dp, p, rtol=0, atol=1e-14)
    assert dh_dq.abs().max() > 1e-6  # the potential is not trivial
    dh_dq2, _ = hamiltonian_grads(model, q + 0.3, p)
    assert (dh_dq2 - dh_dq).abs().max() > 1e-6
    torch.testing.assert_close(model(q, p), 0.5 * p.pow(2).sum((-2, -1)) + model.potential_energy(q))
    assert symplectic_defect(leapfrog_step, model, q[:1], p[:1]) < 1e-10


@pytest.mark.parametrize("kind", ["lie", "mlp"])
def test_residual_kinetic_adds_unit_mass_to_the_full_learned_h(kind):
    """ResidualLie/MLPHamiltonian: H = |p|^2 / 2 + H_phi(q, p), with H_phi the paper's
    non-separable network: it is exactly the learned H (same parameters) plus the unit-mass
    kinetic energy, so dH/dp = p + dH_phi/dp, and its force dH/dq depends on p, which no
    separable H can do."""
    torch.manual_seed(4)
    kw = dict(num_slots=3, dim=16, width=16, layers=1) | (dict(heads=2) if kind == "lie" else {})
    cls, core = (ResidualLieHamiltonian, InvariantHamiltonian) if kind == "lie" else \
        (ResidualMLPHamiltonian, MLPHamiltonian)
    model, learned = cls(**kw).double(), core(**kw).double()
    learned.load_state_dict(model.state_dict())
    q, p = slots(2, 3, dim=16, seed=21)
    torch.testing.assert_close(model(q, p), learned(q, p) + 0.5 * p.pow(2).sum((-2, -1)))
    dh_dq, dh_dp = hamiltonian_grads(model, q, p)
    assert (dh_dp - p).abs().max() > 1e-6                           # the learned part reaches dq/dt
    dh_dq2, _ = hamiltonian_grads(model, q, 2 * p)
    assert (dh_dq2 - dh_dq).abs().max() > 1e-6                      # the force depends on p
    if kind == "lie":
        with pytest.raises(ConfigError, match="separable"):
            cls(**kw, separable=True)


def test_metric_kinetic_starts_as_unit_mass_and_learns_a_velocity_squared_force():
    """MetricLieHamiltonian: H = 1/2 sum_i |L_i(q) p~_i|^2 + V(q) with L_i = I at initialisation,
    so it starts as the quadratic form (same V, dH/dp = p). Once L depends on q, the kinetic
    energy stays exactly quadratic in p (K(q, s p) = s^2 K(q, p)), dq/dt is no longer p, and the
    force -dH/dq gains a part quadratic in p: the centripetal kind no separable H can give."""
    kw = dict(num_slots=3, dim=16, layers=1, heads=2, width=16)
    torch.manual_seed(4)
    model, after = MetricLieHamiltonian(**kw).double(), torch.rand(3)
    torch.manual_seed(4)
    quadratic, after_quadratic = QuadraticLieHamiltonian(**kw).double(), torch.rand(3)
    # the zero L_i - I draws nothing: every weight, and what is drawn next, are as with the quadratic form
    torch.testing.assert_close(after, after_quadratic, rtol=0, atol=0)
    assert set(model.state_dict()) - set(quadratic.state_dict()) == {"metric.weight", "metric.bias"}
    for name, value in quadratic.state_dict().items():
        torch.testing.assert_close(model.state_dict()[name], value, rtol=0, atol=0)
    q, p = slots(2, 3, dim=16, seed=21)
    torch.testing.assert_close(model(q, p), quadratic(q, p))
    dh_dq, dh_dp = hamiltonian_grads(model, q, p)
    torch.testing.assert_close(dh_dp, p, rtol=0, atol=1e-12)
    torch.testing.assert_close(dh_dq, hamiltonian_grads(quadratic, q, p)[0])
    perturb_metric(model, seed=1)
    potential = quadratic.potential_energy(q)
    kinetic = model(q, p) - potential
    assert kinetic.min() > 0
    torch.testing.assert_close(model(q, 3 * p) - potential, 9 * kinetic)   # homogeneous of degree 2
    dh_dq, dh_dp = hamiltonian_grads(model, q, p)
    assert (dh_dp - p).abs().max() > 1e-4                               # a mass that depends on q
    force = lambda s: hamiltonian_grads(model, q, s * p)[0] - hamiltonian_grads(model, q, 0 * p)[0]
    torch.testing.assert_close(force(2.0), 4 * force(1.0))              # quadratic in the velocity
    assert force(1.0).abs().max() > 1e-4
    with pytest.raises(ConfigError, match="separable"):
        MetricLieHamiltonian(**kw, separable=True)


@pytest.mark.parametrize("bound", [0.5, 0.9, 0.0])
def test_metric_bound_keeps_the_inverse_mass_in_its_interval(bound):
    """mass_factor: |L_i - I|_2 < b however large the learned map, so the inverse mass L^T L stays in
    ((1 - b)^2, (1 + b)^2); b = 0 leaves it unbounded (an unbounded fit grew the mass without limit)."""
    model = MetricLieHamiltonian(num_slots=3, dim=16, layers=1, heads=2, width=16, metric_bound=bound).double()
    perturb_metric(model, seed=2, scale=10.0)  # far beyond the bound
    x = torch.randn(4, 3, 16, generator=gen(3), dtype=f64)
    eig = torch.linalg.eigvalsh(model.mass_factor(x).transpose(-1, -2) @ model.mass_factor(x))  # (4, 3, 16)
    if not bound:
        assert eig.max() > 100
        return
    assert eig.min() > (1 - bound) ** 2 and eig.max() < (1 + bound) ** 2
    # the bound is reached, by a large map of rank one (a single direction made heavy or light)
    u = torch.randn(16, generator=gen(4), dtype=f64)
    u = u / u.norm()
    with torch.no_grad():
        model.metric.weight.zero_()
        for sign, edge in ((-1, (1 - bound) ** 2), (1, (1 + bound) ** 2)):
            model.metric.bias.copy_(sign * 1e3 * torch.outer(u, u).flatten())
            eig = torch.linalg.eigvalsh(model.mass_factor(x).transpose(-1, -2) @ model.mass_factor(x))
            extreme = eig.min() if sign < 0 else eig.max()
            torch.testing.assert_close(extreme, torch.tensor(edge, dtype=f64), rtol=1e-3, atol=0)
            assert (1 - bound) ** 2 < eig.min() and eig.max() < (1 + bound) ** 2
    with pytest.raises(ConfigError, match="metric_bound"):
        MetricLieHamiltonian(num_slots=3, dim=16, metric_bound=1.0)


# ----------------------------------------------------------------------------- naming and checking variants
def test_an_unknown_variant_is_refused_naming_the_valid_ones():
    with pytest.raises(ConfigError, match=r"unknown research variant\(s\) \['cubic_kinetic'\]") as err:
        build(["cubic_kinetic"])
    assert all(f"'{name}'" in str(err.value) for name in VARIANTS)
    with pytest.raises(ConfigError, match="must be a list of variant names"):
        load_config(["tiny"], ["research.variants=velocity"])


@pytest.mark.parametrize("name", sorted(n for n, v in VARIANTS.items() if v.kind != "loss"))
def test_a_variant_of_dreamsacs_world_model_is_refused_with_dreamerv3(name):
    with pytest.raises(ConfigError, match=rf"research variant\(s\) \['{name}'\] change DreamSAC's world model"):
        build([name], method="dreamerv3")


def test_loss_variants_but_hill_apply_to_dreamerv3():
    for name in ("overshoot", "latent_overshoot"):
        wm = build([name], method="dreamerv3")
        assert [t.variant_name for t in wm.extra_losses] == [name] and wm.dynamics.hamiltonian is None
    assert [v.name for v in selected(cfg_of(["overshoot", "latent_overshoot"], method="dreamerv3"))] == \
        ["overshoot", "latent_overshoot"]


def test_a_repeated_variant_is_refused():
    with pytest.raises(ConfigError, match=r"names a variant twice: \['velocity', 'mean_start', 'velocity'\]"):
        build(["velocity", "mean_start", "velocity"])
    with pytest.raises(ConfigError, match="twice"):
        build(["overshoot", "overshoot"])


def test_variants_whose_classes_cannot_be_ordered_are_refused_in_one_line():
    """velocity already is a quadratic_kinetic subclass: named after it there is no method order.
    Both decide the dynamics, so `selected` refuses the pair first; `compose` refuses any order
    that cannot be linearised by itself."""
    from dreamsac.research import compose
    from dreamsac.research.dynamics import BlackBox, BlackBoxVelocity, QuadraticKinetic, Velocity
    from dreamsac.world_model.hssm import HamiltonianSSM

    for variants in (["quadratic_kinetic", "velocity"], ["black_box", "black_box_velocity"]):
        with pytest.raises(ConfigError, match=rf"research variants \['{variants[0]}', '{variants[1]}'\] each decide"):
            build(variants)
    for classes, names in (([QuadraticKinetic, Velocity], "'quadratic_kinetic', 'velocity'"),
                           ([BlackBox, BlackBoxVelocity], "'black_box', 'black_box_velocity'")):
        with pytest.raises(ConfigError, match=rf"research variants \[{names}\] cannot be combined"):
            compose(HamiltonianSSM, classes)


def test_a_keyword_a_variant_does_not_take_or_that_two_share_is_refused():
    """research.<name> is the variant's keyword arguments: one it does not take is a ConfigError
    naming the variants, and two ssm variants may not both set one keyword."""
    cfg = cfg_of(VELOCITY)
    cfg.research["velocity"] = Config({"sigma": 0.1})                             # past the config's key check
    with pytest.raises(ConfigError, match=r"research.variants \['velocity'\].*unexpected keyword.*sigma"):
        build_world_model(SPACE, 2, cfg)
    cfg = cfg_of(["prior_noise", "metric_kinetic"])
    cfg.research["metric_kinetic"] = Config({"metric_bound": 0.5, "sigma": 0.2})
    with pytest.raises(ConfigError, match=r"'metric_kinetic' repeats the keywords \['sigma'\]"):
        build_world_model(SPACE, 2, cfg)


def test_the_registry_refuses_a_second_name_and_an_unknown_kind():
    before = dict(VARIANTS)
    with pytest.raises(ValueError, match="'velocity' is registered twice"):
        variant("velocity", "ssm")(type("Again", (HamiltonianSSM,), {}))
    with pytest.raises(ValueError, match=r"unknown variant kind 'optimizer'.*'ssm', 'world_model', 'loss'"):
        variant("adam", "optimizer")
    assert VARIANTS == before


# ----------------------------------------------------------------------------- old keys
@pytest.mark.parametrize("key", sorted(MOVED))
def test_an_old_flat_key_in_set_is_refused_naming_its_new_place(key):
    with pytest.raises(ConfigError, match=re.escape(f"unknown config key '{key}' ({key} is now {MOVED[key]}")):
        load_config(["tiny"], [f"{key}=1"])


def test_the_old_velocity_key_names_the_velocity_variant():
    with pytest.raises(ConfigError, match=r"'dreamsac.momentum' \(dreamsac.momentum is now research.variants="
                                          r"\[velocity\]"):
        load_config(["tiny"], ["dreamsac.momentum=velocity"])
    with pytest.raises(ConfigError, match=r"research.variants=\[mean_start\]"):
        load_config(["tiny"], ["dreamsac.prior_from=mode"])


def _get(tree: dict, dotted: str):
    for part in dotted.split("."):
        if not isinstance(tree, dict) or part not in tree:
            return None
        tree = tree[part]
    return tree


def test_a_pre_refactor_run_config_upgrades_to_the_model_it_trained():
    """tests/data/legacy_run: a run's config.yaml written before research: existed, and its world
    model's state-dict keys and shapes (and the optimiser's group sizes): read back, it names the
    variants it trained with, and builds exactly that model."""
    stored = json.loads((LEGACY / "model.json").read_text())
    raw = read_file(LEGACY / "config.yaml")
    assert "research" not in raw and raw["dreamsac"]["momentum"] == "velocity"
    cfg = load_saved(LEGACY / "config.yaml")
    assert cfg.research.variants == ["velocity", "mean_start", "prior_noise", "slot_decoder", "latent_overshoot"]
    assert cfg.research.prior_noise == {"sigma": 0.05, "dirs": "all"}
    assert cfg.research.latent_overshoot == {"steps": 8, "starts": 0, "scale": 1.0}
    assert cfg.model.group_lr == {"prior_std": 0.001, "dynamics": 0.0}
    assert (cfg.dreamsac.train_integrator, cfg.dreamsac.imag_integrator) == ("symplectic_euler", "symplectic_euler")
    assert not [k for k in MOVED if _get(cfg.to_dict(), k) is not None]          # no old key survives
    assert upgrade_legacy(cfg.to_dict(), saved=True) == cfg.to_dict()             # an upgraded tree stays
    torch.manual_seed(0)
    wm = build_world_model(SPACE, 1, cfg)
    assert {k: list(v.shape) for k, v in wm.state_dict().items()} == stored["wm_state_dict"]
    assert [t.variant_name for t in wm.extra_losses] == ["latent_overshoot"]
    agent = Agent(SPACE, 1, cfg)
    assert [len(g["params"]) for g in agent.wm_opt.param_groups] == stored["wm_opt_groups"]
    v3 = {**raw, "method": "dreamerv3"}                                            # a DreamerV3 run of then:
    up = upgrade_legacy(v3, saved=True)                                           # only its loss variants
    assert up["research"] == {"variants": ["latent_overshoot"],
                              "latent_overshoot": {"steps": 8, "starts": 0, "scale": 1.0}}
    assert "group_lr" not in up["model"]


LEGACY_TREES = [  # (an old config tree, the research section it becomes, anything else it sets)
    ({"dreamsac": {"kinetic": "quadratic"}}, {"variants": ["quadratic_kinetic"]}, {}),
    ({"dreamsac": {"kinetic": "residual"}}, {"variants": ["residual_kinetic"]}, {}),
    ({"dreamsac": {"kinetic": "metric", "metric_bound": 0.2}},
     {"variants": ["metric_kinetic"], "metric_kinetic": {"metric_bound": 0.2}}, {}),
    ({"dreamsac": {"kinetic": "learned"}}, {"variants": []}, {}),
    ({"dreamsac": {"momentum": "velocity", "kinetic": "quadratic", "train_integrator": "symplectic_euler"}},
     {"variants": ["velocity"]}, {"dreamsac.train_integrator": "symplectic_euler"}),
    ({"dreamsac": {"dynamics": "mlp"}}, {"variants": ["black_box"]}, {}),
    ({"dreamsac": {"dynamics": "mlp", "momentum": "velocity"}}, {"variants": ["black_box_velocity"]}, {}),
    ({"dreamsac": {"prior_from": "mean"}}, {"variants": ["mean_start"]}, {}),
    ({"dreamsac": {"first_prior": "step"}}, {"variants": ["integrated_first_prior"]}, {}),
    ({"dreamsac": {"first_prior": "initial"}}, {"variants": []}, {}),
    ({"dreamsac": {"kinetic": "quadratic", "prior_noise": 0.2, "prior_noise_dirs": "across"}},
     {"variants": ["quadratic_kinetic", "prior_noise"], "prior_noise": {"sigma": 0.2, "dirs": "across"}}, {}),
    ({"dreamsac": {"decoder_input": "slots"}}, {"variants": ["slot_decoder"]}, {}),
    ({"dreamsac": {"decoder_input": "full"}}, {"variants": []}, {}),
    ({"model": {"overshoot": 4, "overshoot_starts": 2, "loss_scales": {"overshoot": 0.5}}},
     {"variants": ["overshoot"], "overshoot": {"steps": 4, "starts": 2, "scale": 0.5}}, {}),
    ({"model": {"latent_overshoot": 8}},
     {"variants": ["latent_overshoot"], "latent_overshoot": {"steps": 8, "starts": 1, "scale": 0.5}}, {}),
    ({"model": {"loss_scales": {"hill": 2.0}}, "dreamsac": {"kinetic": "quadratic", "hill_margin": 0.1}},
     {"variants": ["quadratic_kinetic", "hill"], "hill": {"margin": 0.1, "scale": 2.0}}, {}),
    ({"dreamsac": {"prior_std_lr": 0.01}}, {"variants": []},
     {"model.group_lr.prior_std": 0.01, "model.group_lr.dynamics": 0.0}),
    ({"dreamsac": {"dynamics_lr": 0.003, "dynamics": "mlp"}}, {"variants": ["black_box"]},
     {"model.group_lr.prior_std": 0.0, "model.group_lr.dynamics": 0.003}),
]


@pytest.mark.parametrize("tree,research,other", LEGACY_TREES)
def test_upgrade_legacy_maps_each_old_key_to_its_variant(tree, research, other):
    """Each old setting (as a run's overrides, `saved=False`) becomes its variant and keywords; the
    result holds no old key, loads under today's config and builds."""
    old = {"method": "dreamsac", **tree}
    up = upgrade_legacy(old)
    assert up["research"] == research
    assert all(_get(up, k) == v for k, v in other.items()), up
    assert not [k for k in MOVED if _get(up, k) is not None]
    assert old == {"method": "dreamsac", **tree}                                  # the input is left alone
    cfg = load_config(["tiny"], up)
    assert cfg.research.variants == research["variants"]
    build_world_model(SPACE, 2, cfg)


def test_upgrade_legacy_leaves_a_tree_of_today_as_it_is():
    today = {"method": "dreamsac", "research": {"variants": ["velocity"]}, "dreamsac": {"dt": 0.5}}
    assert upgrade_legacy(today) is today and upgrade_legacy(today, saved=True) is today
    plain = {"train": {"steps": 3}}
    assert upgrade_legacy(plain) is plain                                         # overrides with no old key
    assert upgrade_legacy({"method": "dreamsac"}, saved=True)["research"] == {"variants": ["integrated_first_prior"]}


# ----------------------------------------------------------------------------- the paper and the core
def test_the_paper_preset_names_no_research_variant(capsys):
    from dreamsac.cli import main

    assert read_file()["presets"]["paper"]["research"] == {"variants": []}
    assert load_config(["staged"]).research.variants                             # a preset that names some
    for before in ([], ["tiny"], ["staged"], ["probe"]):
        assert load_config([*before, "paper"]).research.variants == []
    assert main(["config", "--preset", "staged", "paper"]) == 0
    assert yaml.safe_load(capsys.readouterr().out)["research"]["variants"] == []
    assert main(["config", "--preset", "paper"]) == 0
    assert yaml.safe_load(capsys.readouterr().out)["research"]["variants"] == []


RESEARCH_WORDS = sorted({"velocity", "overshoot", "hill", "black_box", "black box", "black-box", *VARIANTS})


def research_words(text: str) -> list[str]:
    """The research names in a text, as words or parts of snake_case names (case-insensitive)."""
    return [w for w in RESEARCH_WORDS if re.search(rf"(?<![a-z]){re.escape(w)}(?![a-z])", text, re.I)]


def code_names(source: str) -> str:
    """The identifiers and string constants of a module, without its docstrings and comments."""
    tree = ast.parse(source)
    docs = {id(node.body[0].value) for node in ast.walk(tree)
            if isinstance(node, (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef)) and node.body
            and isinstance(node.body[0], ast.Expr) and isinstance(node.body[0].value, ast.Constant)}
    names = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Constant) and isinstance(node.value, str) and id(node) not in docs:
            names.append(node.value)
        for field in ("id", "attr", "name", "arg", "module"):
            if isinstance(getattr(node, field, None), str):
                names.append(getattr(node, field))
        if isinstance(node, ast.alias):
            names.append(node.name)
    return "\n".join(names)


def test_the_core_world_model_names_no_research_variant():
    """The paper's model knows no experiment: hssm.py and model.py mention none (not even in a
    comment), and no code of dreamsac/world_model/ names one (its docstrings may point to them)."""
    core = ROOT / "dreamsac" / "world_model"
    for name in ("hssm.py", "model.py"):
        assert research_words((core / name).read_text()) == [], name
    for f in sorted(core.glob("*.py")):
        assert research_words(code_names(f.read_text())) == [], f.name
    # the checks can fail
    assert research_words("# the black-box prior") == ["black-box"]
    assert research_words("x = dyn.velocity_momenta(post)") == ["velocity"]
    src = 'def f(wm):\n    """The `overshoot` term."""\n    # hill\n    return wm.terms["latent_overshoot"]\n'
    assert research_words(code_names(src)) == ["latent_overshoot", "overshoot"]
    assert research_words(code_names('def f():\n    """velocity"""\n')) == []


def test_one_dt_default():
    """Δt = 0.1 (paper Table 7) is written once: the yaml's dreamsac.dt and the paper preset's are
    integrators.DT, the default of HamiltonianSSM and of integrators.rollout."""
    from dreamsac.world_model.integrators import rollout

    spec = read_file()
    assert spec["defaults"]["dreamsac"]["dt"] == DT == 0.1
    assert spec["presets"]["paper"]["dreamsac"]["dt"] == DT
    assert inspect.signature(HamiltonianSSM.__init__).parameters["dt"].default == DT
    assert inspect.signature(rollout).parameters["dt"].default == DT


# ----------------------------------------------------------------------------- system identification
SYSID = ["research.sysid.horizon=10"]


def test_sysid_trains_h_through_the_open_loop_alone():
    """With one context frame and no KL, the only way the loss reaches H_phi and g is the
    integrated open loop: the prior's dynamics are fitted over the horizon they are scored on.
    The filter objective's gradient on H is there too, but from the one-step KLs alone."""
    agent = make(["sysid"], [*SYSID, "research.sysid.context=1", "research.sysid.kl_scale=0", "model.loss_scales.vr=0"])
    data = batch(B=2, T=16)
    grads, metrics = wm_grads(agent, data)
    h = [g for k, g in grads.items() if k.startswith("dynamics.hamiltonian.")]
    assert sum(float(g.abs().sum()) for g in h) > 0 and metrics["wm/open_loop_steps"] == 10
    assert metrics["wm/open_loop_image_loss"] > 0


@pytest.mark.parametrize("encoder", ["filter", "stacked"])
def test_sysid_open_loop_sees_only_the_context(encoder):
    """The window's states after the context depend on the context frames and the actions, not
    on the frames they are scored against: changing those frames moves the loss, not the states."""
    agent = make(["sysid"], [*SYSID, f"research.sysid.initial_encoder={encoder}", "model.loss_scales.vr=0"])
    agent.eval()
    data = batch(B=2, T=16)
    other = {**data, "image": data["image"].copy()}
    other["image"][:, 5:] = 255 - other["image"][:, 5:]
    out = []
    for d in (data, other):
        torch.manual_seed(3)
        with torch.no_grad():
            loss, states, _ = agent.wm.loss(agent.to_torch(d))
        out.append((float(loss), states))
    (l1, s1), (l2, s2) = out
    frames = agent.wm.state_frames(16)
    assert s1["stoch"].shape[1] == frames.stop - frames.start == (15 if encoder == "filter" else 11)
    assert torch.equal(s1["stoch"], s2["stoch"]) and l1 != l2


def test_sysid_decodes_from_q_alone_or_from_q_and_p():
    for decode, reads_p in (("q", False), ("qp", True)):
        wm = build(["sysid"], [*SYSID, f"research.sysid.decode={decode}"])
        state = {"stoch": torch.randn(2, wm.dynamics.slots, wm.dynamics.zdim)}
        moved = {**state, "stoch": torch.cat([state["stoch"][..., :wm.dynamics.half],
                                              state["stoch"][..., wm.dynamics.half:] + 1.0], -1)}
        with torch.no_grad():
            same = torch.equal(wm.decode(state), wm.decode(moved))
        assert same != reads_p, decode


def test_sysid_stacked_encoder_kl_is_on_the_initial_state_only():
    """`stacked`: KL(q(Z_{C-1} | x_{0:C}) || N(0, I)), one Gaussian per chunk, HGN's."""
    from dreamsac.world_model.hssm import diagonal_kl

    wm = build(["sysid"], [*SYSID, "research.sysid.initial_encoder=stacked"])
    ctx = {k: torch.as_tensor(v[:, :5]) for k, v in batch(B=2, T=16).items()}
    torch.manual_seed(0)
    states, start, kl = wm.infer_start(ctx)
    assert states["stoch"].shape[1] == 1 and kl.shape == (2,)
    unit = {"mean": torch.zeros_like(start["mean"]), "std": torch.ones_like(start["std"])}
    assert torch.allclose(kl, diagonal_kl(start, unit))


def test_sysid_stacked_episode_states_are_its_own_sliding_window_states():
    """What the probes read (H against E, the read-outs) from a stacked-frame sysid model: Z_t
    from frames t-C+1..t, from t = C - 1 on, which is what the model's open loops start from
    (not its filter, which is never trained); the filter variant and the core keep the posterior."""
    wm = build(["sysid"], [*SYSID, "research.sysid.initial_encoder=stacked"]).eval()
    data = {k: torch.as_tensor(v) for k, v in batch(B=2, T=12).items()}
    with torch.no_grad():
        states, first = wm.episode_states(data)
        assert first == 4 and states["stoch"].shape[:2] == (2, 8)
        for t in (4, 9, 11):
            mean, _ = wm.initial_encoder(data["image"][:, t - 4:t + 1])
            assert torch.allclose(states["stoch"][:, t - 4], mean, atol=1e-5)
        assert torch.allclose(states["stoch"][:, -1], wm.observe_context(data)["stoch"], atol=1e-5)
        for other in (build(["sysid"], SYSID).eval(), build([], []).eval()):
            torch.manual_seed(1)
            post, first = other.episode_states(data)
            torch.manual_seed(1)
            want, _ = other.dynamics.observe(other.embed(data), data["action"], data["is_first"])
            assert first == 0 and torch.equal(post["stoch"], want["stoch"])


def test_sysid_time_reversal_only_where_it_is_the_same_physics():
    from dreamsac.research.sysid import time_reversed

    data = {k: torch.as_tensor(v) for k, v in batch(B=64, T=8).items()}
    data["action"][:32] = 0                       # zero-action chunks may be reversed
    data["is_first"][40:, 4] = True               # (those have actions anyway)
    data["action"][16:32, 3] = 0.5                # one action: not reversible
    torch.manual_seed(0)
    out = time_reversed(data, 6)
    flipped = [b for b in range(64) if not torch.equal(out["image"][b], data["image"][b])]
    assert flipped and all(b < 16 for b in flipped)                                # only zero-action chunks
    b = flipped[0]
    assert torch.equal(out["image"][b, :6], data["image"][b, :6].flip(0))          # the first 6 steps reversed
    assert torch.equal(out["image"][b, 6:], data["image"][b, 6:])                  # the rest as it was
    assert torch.equal(out["action"], data["action"]) and torch.equal(out["is_first"], data["is_first"])


def test_sysid_refuses_a_window_longer_than_the_chunk_and_unknown_choices():
    with pytest.raises(ConfigError, match="replay.length=16.*research.sysid.horizon=11"):
        build(["sysid"])                          # 5 + 30 > 16
    with pytest.raises(ConfigError, match="research.sysid.decode"):
        load_config(["tiny"], ["method=dreamsac", "research.sysid.decode=p"])
    with pytest.raises(ConfigError, match="use method=dreamsac"):
        build(["sysid"], SYSID, method="dreamerv3")


def test_separable_mlp_h_is_k_of_p_plus_v_of_q():
    from dreamsac.research.kinetic import SeparableMLPHamiltonian

    torch.manual_seed(0)
    h = SeparableMLPHamiltonian(num_slots=2, dim=8, width=16, layers=2).double()
    q, p = slots(3, 2, dim=8, seed=1)
    q2, p2 = slots(3, 2, dim=8, seed=2)
    rel_close(h(q, p) + h(q2, p2), h(q, p2) + h(q2, p))       # separable: mixed terms cancel
    rel_close(h(q, p), h.kinetic_energy(p) + h.potential_energy(q))
    assert (h(q, p) - h(q2, p)).abs().min() > 1e-6 and (h(q, p) - h(q, p2)).abs().min() > 1e-6


@pytest.mark.slow
def test_sysid_agent_trains_pretrains_and_finetunes(tmp_path):
    """The agent works with the system-identification objective: train, reward-free pretraining
    with symmetry curiosity, and the paper's finetune loop from that checkpoint, end to end."""
    from dreamsac import checkpoint as ckpt
    from dreamsac.cli import main

    common = ["--env", "probe:pendulum", "--preset", "tiny", "--set", "train.log_every=50", "train.progress=false",
              "research.variants=[sysid]", "research.sysid.horizon=10"]
    assert main(["train", "--method", "dreamsac", "--logdir", str(tmp_path / "train"), *common,
                 "train.steps=112"]) == 0
    assert main(["pretrain", "--explore", "symmetry", "--method", "dreamsac", "--logdir", str(tmp_path / "pre"),
                 *common, "train.steps=112"]) == 0
    assert main(["finetune", "--from", str(tmp_path / "pre"), "--env", "probe:pendulum", "--mode", "finetune",
                 "--logdir", str(tmp_path / "fine"), "--set", "train.steps=112", "train.progress=false"]) == 0
    for run in ("train", "pre", "fine"):
        rows = [json.loads(line) for line in (tmp_path / run / "metrics.jsonl").read_text().splitlines()]
        assert rows[-1]["wm/open_loop_steps"] == 10 and np.isfinite(rows[-1]["wm/loss"]), run
        cfg = yaml.safe_load((tmp_path / run / "config.yaml").read_text())
        assert cfg["research"]["variants"] == ["sysid"], run
    assert ckpt.load_checkpoint(tmp_path / "fine" / "checkpoint.pt")["counters"]["updates"] > 0


def test_sysid_starts_from_its_own_c_frames_whatever_the_context_given():
    """The stacked encoder reads exactly C frames: a longer context is cut to its last C (the
    prediction strips and evaluation give 5), a shorter one is one clear error."""
    wm = build(["sysid"], [*SYSID, "research.sysid.initial_encoder=stacked", "research.sysid.context=3"])
    wm.eval()
    d = {k: torch.as_tensor(v) for k, v in batch(B=2, T=16).items()}
    with torch.no_grad():
        torch.manual_seed(0)
        a = wm.observe_context({k: v[:, :5] for k, v in d.items()})
        torch.manual_seed(0)
        b = wm.observe_context({k: v[:, 2:5] for k, v in d.items()})
        assert torch.equal(a["stoch"], b["stoch"])
        assert wm.predict_video(d, 5).shape == (2, 16, 64, 64, 3)
    with pytest.raises(ValueError, match="from 3 frames; 2 were given"):
        wm.observe_context({k: v[:, :2] for k, v in d.items()})
