"""pretrain -> finetune round trips from pixels: what is frozen stays bit-identical."""

import json

import pytest
import torch

from dreamsac import checkpoint as ckpt
from dreamsac.adaptation import group_of, plan, transfer
from dreamsac.agent import Agent
from dreamsac.cli import main
from dreamsac.config import Config, load_config
from dreamsac.errors import DreamsacError
from dreamsac.research import build_world_model

pytestmark = pytest.mark.slow
COMMON = ["--preset", "tiny", "--set", "train.progress=false", "train.log_every=50"]


@pytest.fixture(scope="module")
def pretrained(tmp_path_factory):
    """A tiny dreamsac pretraining run on DMC (RND exploration, a few updates)."""
    logdir = tmp_path_factory.mktemp("pre") / "run"
    assert main(["pretrain", "--explore", "rnd", "--method", "dreamsac", "--env", "dmc:cartpole_swingup",
                 "--logdir", str(logdir), *COMMON, "train.steps=106"]) == 0
    return logdir


def finetune(source, logdir, mode, env="dmc:cartpole_swingup", extra=()):
    return main(["finetune", "--from", str(source), "--env", env, "--mode", mode, "--logdir", str(logdir),
                 "--set", "train.steps=108", "train.prefill=100", "train.progress=false", *extra])


# What each mode may change in the world model, written out independently of `plan`: every other
# world-model tensor must come back bit-identical.
H_AND_G = ("wm.dynamics.hamiltonian.", "wm.dynamics.input_matrix.")
MAY_CHANGE = {
    "zero-shot": ("wm.reward_head.",),
    "finetune": (*H_AND_G, "wm.reward_head."),                         # the paper's loop (Supp. C.5)
    "finetune-h": (*H_AND_G, "wm.reward_head.", "wm.cont_head."),
    "finetune-wm": None,                                               # all but the encoder
}


@pytest.mark.parametrize("mode", ["zero-shot", "finetune", "finetune-h", "finetune-wm"])
def test_freezing_is_exact(pretrained, tmp_path, mode):
    assert finetune(pretrained, tmp_path / mode, mode) == 0
    src = ckpt.load_checkpoint(pretrained / "checkpoint.pt")["agent"]
    out = ckpt.load_checkpoint(tmp_path / mode / "checkpoint.pt")
    new = out["agent"]
    assert out["counters"]["updates"] == 9 and out["config"]["adapt"]["mode"] == mode
    lrs = plan(mode, 1e-4, 1e-5)
    groups = build_world_model({"image": (64, 64, 3)}, 1, Config(out["config"])).param_groups()
    for k, v in new.items():
        if not k.startswith("wm.") or "augment" in k:
            continue
        group = group_of(k[3:], groups)
        if lrs[group] is None:                                   # frozen by the plan: bit-identical
            assert torch.equal(v, src[k]), k
        if MAY_CHANGE[mode] is not None and not k.startswith(MAY_CHANGE[mode]):
            assert torch.equal(v, src[k]), f"{mode} changed {k}"
    moved = lambda prefix: any(not torch.equal(new[k], src[k]) for k in new if k.startswith(prefix))
    assert moved("wm.reward_head")                              # re-initialised and trained
    assert moved("ac.actor") and moved("ac.critic")
    if mode == "zero-shot":
        assert not moved("wm.dynamics.hamiltonian") and not moved("wm.decoder")
    else:
        assert moved("wm.dynamics.hamiltonian") and moved("wm.dynamics.input_matrix")
    if mode == "finetune-h":
        assert moved("wm.cont_head")
    if mode == "finetune-wm":
        assert moved("wm.decoder") and moved("wm.dynamics.gru") and not moved("wm.encoder")
    assert not any(k.startswith("explorer.") for k in new)     # intrinsic behaviour discarded
    table = json.loads((tmp_path / mode / "adaptation.json").read_text())
    status = {r["module"]: r["status"] for r in table["modules"]}
    assert status["wm/encoder"] == "frozen" and status["wm/reward"] == "re-initialised"
    assert status["wm/dynamics"] == ("frozen" if mode == "zero-shot" else "fine-tuned")
    if mode in ("finetune", "finetune-h"):
        assert status["wm/decoder"] == status["wm/deter"] == status["wm/prior"] == "frozen"
    lr = {r["module"]: r["lr"] for r in table["modules"]}
    if mode != "zero-shot":
        assert lr["wm/dynamics"] == 1e-5
    if mode == "finetune-wm":
        assert lr["wm/decoder"] == 1e-4


def test_resume_keeps_freezing(pretrained, tmp_path):
    run = tmp_path / "ft"
    assert finetune(pretrained, run, "finetune") == 0
    assert main(["finetune", "--logdir", str(run), "--resume", "--set", "train.steps=112",
                 "train.progress=false"]) == 0
    src = ckpt.load_checkpoint(pretrained / "checkpoint.pt")["agent"]
    new = ckpt.load_checkpoint(run / "checkpoint.pt")
    assert new["counters"]["step"] == 112
    encoder = [k for k in new["agent"] if k.startswith("wm.encoder.")]
    assert encoder and all(torch.equal(new["agent"][k], src[k]) for k in encoder)


def test_mismatched_checkpoints_fail_clearly(pretrained, tmp_path, capsys):
    assert finetune(pretrained, tmp_path / "a", "finetune", env="fetch:reach") == 2   # other obs/actions
    assert "does not fit this model" in capsys.readouterr().err
    assert main(["finetune", "--from", str(pretrained), "--env", "dmc:cartpole_swingup", "--mode", "zero-shot",
                 "--method", "dreamerv3", "--logdir", str(tmp_path / "b")]) == 2
    assert "is a 'dreamsac' model" in capsys.readouterr().err
    assert finetune(tmp_path / "nothing", tmp_path / "c", "finetune") == 2
    assert "no pretrained checkpoint" in capsys.readouterr().err


def test_fetch_round_trip_zero_shot(tmp_path):
    pre = tmp_path / "pre"
    assert main(["pretrain", "--explore", "random", "--method", "dreamerv3", "--env", "fetch:reach",
                 "--logdir", str(pre), *COMMON, "train.steps=104"]) == 0
    assert finetune(pre, tmp_path / "zs", "zero-shot", env="fetch:reach") == 0
    src = ckpt.load_checkpoint(pre / "checkpoint.pt")["agent"]
    new = ckpt.load_checkpoint(tmp_path / "zs" / "checkpoint.pt")["agent"]
    assert all(torch.equal(new[k], src[k]) for k in new if k.startswith("wm.dynamics."))
    assert any(not torch.equal(new[k], src[k]) for k in new if k.startswith("wm.reward_head."))


def test_finetune_on_a_variant_uses_its_test_split(pretrained, tmp_path, capsys):
    run = tmp_path / "gravity"
    assert finetune(pretrained, run, "finetune", extra=["--variant", "gravity"]) == 0
    table = json.loads((run / "adaptation.json").read_text())
    assert (table["variant"], table["split"]) == ("gravity", "test")
    cfg = ckpt.load_checkpoint(run / "checkpoint.pt")["config"]
    assert cfg["env"]["variant"] == "gravity" and cfg["env"]["split"] == "test"
    assert finetune(pretrained, tmp_path / "bad", "finetune", extra=["--variant", "heavy"]) == 2
    err = capsys.readouterr().err
    assert "not defined for dmc:cartpole_swingup" in err and "gravity" in err


def test_a_quadratic_run_adapts_into_a_learned_mass_and_nothing_else_may_be_missing(capsys):
    """`fit --from QUADRATIC_RUN --set research.variants=[metric_kinetic]`: the mass factor is the one
    parameter the source may lack (it starts at L = I), so the adapted model's H and prior step
    are the source's; a source lacking any other weight is still refused."""
    torch.manual_seed(0)
    space = {"image": (64, 64, 3)}
    src = Agent(space, 2, load_config(["tiny"], ["method=dreamsac", "research.variants=[quadratic_kinetic]"]))
    cfg = load_config(["tiny"], ["method=dreamsac", "research.variants=[metric_kinetic]"])
    dst = Agent(space, 2, cfg)
    state = {"method": "dreamsac", "agent": src.state_dict()}
    assert not any(".metric." in k for k in state["agent"])
    transfer(dst, state, cfg)
    assert "hamiltonian.metric" in capsys.readouterr().out        # said what was not loaded
    h_src, h_dst = src.wm.dynamics.hamiltonian, dst.wm.dynamics.hamiltonian
    assert all(torch.count_nonzero(p) == 0 for p in h_dst.metric.parameters())
    q, p = torch.randn(2, 5, cfg.dreamsac.slots, cfg.dreamsac.coord_dim).unbind(0)  # (B, N, D) each
    assert torch.allclose(h_dst(q, p), h_src(q, p), atol=1e-5)
    z, a = torch.cat((q, p), -1), torch.randn(5, 2)                 # (B, N, Z), (B, A)
    for integrator in ("euler", "leapfrog"):
        assert torch.allclose(dst.wm.dynamics.step_mean(z, a, integrator),
                              src.wm.dynamics.step_mean(z, a, integrator), atol=1e-5)
    with torch.no_grad():                                         # the metric does change H once it moves
        next(h_dst.metric.parameters()).normal_()
    assert not torch.allclose(h_dst(q, p), h_src(q, p), atol=1e-5)
    other = next(k for k in state["agent"] if k.startswith("wm.dynamics.hamiltonian.potential."))
    del state["agent"][other]
    with pytest.raises(DreamsacError, match="missing"):
        transfer(Agent(space, 2, cfg), state, cfg)
    quadratic = load_config(["tiny"], ["method=dreamsac", "research.variants=[quadratic_kinetic]"])
    with pytest.raises(DreamsacError, match="missing"):           # nor into a model with no such extension
        transfer(Agent(space, 2, quadratic), state, quadratic)
