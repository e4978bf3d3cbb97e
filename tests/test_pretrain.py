"""Tiny `dreamsac pretrain` runs from pixels for every exploration choice."""

import json

import pytest

from dreamsac import checkpoint as ckpt
from dreamsac.cli import main

pytestmark = pytest.mark.slow


@pytest.mark.parametrize("explore,method,env", [("symmetry", "dreamsac", "dmc:reacher_easy"),
                                                ("rnd", "dreamerv3", "fetch:reach"),
                                                ("icm", "dreamerv3", "dmc:cartpole_swingup"),
                                                ("plan2explore", "dreamsac", "fetch:reach"),
                                                ("random", "dreamerv3", "dmc:cartpole_swingup")])
def test_pretrain_each_exploration(tmp_path, explore, method, env):
    logdir = tmp_path / explore
    assert main(["pretrain", "--explore", explore, "--method", method, "--env", env, "--preset", "tiny",
                 "--logdir", str(logdir), "--set", "train.steps=112", "train.log_every=50",
                 "train.progress=false"]) == 0
    state = ckpt.load_checkpoint(logdir / "checkpoint.pt")
    assert state["explore"] == explore and state["counters"]["updates"] == 13
    rows = [json.loads(line) for line in (logdir / "metrics.jsonl").read_text().splitlines()]
    last = rows[-1]
    assert "wm/loss" in last
    assert "ac/actor_loss" not in last                       # the task actor is not trained
    assert not any(k.startswith("ac.") and "updates" in k and int(v) > 0 for k, v in state["agent"].items())
    novelty = {"symmetry": "explore/r_rnd_raw", "rnd": "explore/r_rnd_raw", "icm": "explore/r_icm_raw",
               "plan2explore": "explore/r_plan2explore_raw", "random": None}[explore]
    if novelty:                                              # a prediction error: positive, finite
        assert 0 < last[novelty] < float("inf"), (novelty, last.get(novelty))
    if explore == "symmetry":
        assert 0 < last["explore/w"] < 1e-2                  # ~112 / 5e5 steps into the anneal
        assert last["explore/work_raw"] >= 0 and "explore/r_sym_norm" in last
        assert last["explore/real_abs_delta_h"] >= 0
    if explore == "random":
        assert not any(k.startswith("explorer.") for k in state["agent"])
    else:                                                    # the intrinsic actor-critic learnt every update
        assert int(state["agent"]["explorer.ac.updates"]) == 13
        assert 0 < last["explore/actor_grad_norm"] < float("inf")
        assert last["explore/ac_imag_reward"] != 0
    assert any(k.startswith("wm.") for k in state["agent"])   # what adaptation loads


def test_symmetry_needs_a_hamiltonian(tmp_path, capsys):
    assert main(["pretrain", "--explore", "symmetry", "--method", "dreamerv3", "--env", "dmc:cartpole_swingup",
                 "--preset", "tiny", "--logdir", str(tmp_path / "x"), "--set", "train.steps=5"]) == 2
    assert "needs a Hamiltonian" in capsys.readouterr().err
