"""End-to-end: the tiny preset trains from pixels, checkpoints, resumes and continues."""

import json

import numpy as np
import pytest
import torch

from dreamsac import checkpoint as ckpt
from dreamsac.cli import main
from dreamsac.config import load_config
from dreamsac.train import Trainer

pytestmark = pytest.mark.slow


def rows(logdir):
    return [json.loads(line) for line in (logdir / "metrics.jsonl").read_text().splitlines()]


def run_cli(*args):
    assert main(["train", "--preset", "tiny", "--set", "train.progress=false", *args]) == 0


@pytest.mark.parametrize("env,method,steps", [("dmc:cartpole_swingup", "dreamerv3", 200),
                                              ("fetch:reach", "dreamerv3", 200),
                                              ("dmc:cartpole_swingup", "dreamsac", 120),
                                              ("fetch:reach", "dreamsac", 120)])
def test_train_checkpoint_resume_continues_counters(tmp_path, env, method, steps):
    logdir = tmp_path / "run"
    run_cli("--env", env, "--method", method, "--logdir", str(logdir), "--set", f"train.steps={steps}",
            "train.log_every=50")
    for name in ("config.yaml", "checkpoint.pt", "metrics.jsonl", "tb"):
        assert (logdir / name).exists(), name
    assert list((logdir / "predictions").glob("*.png"))
    first = ckpt.load_checkpoint(logdir / "checkpoint.pt")
    c1 = first["counters"]
    assert first["method"] == method
    assert c1["step"] == steps and c1["updates"] == steps - 99  # tiny: prefill 100, then 1 update/step
    steps_on_disk = sum(len(np.load(f)["is_first"]) for f in (logdir / "replay").glob("*.npz"))
    assert steps_on_disk == steps + 1                 # the steps + the first reset observation

    assert main(["train", "--logdir", str(logdir), "--resume", "--set", f"train.steps={steps + 20}",
                 "train.progress=false"]) == 0
    second = ckpt.load_checkpoint(logdir / "checkpoint.pt")
    c2 = second["counters"]
    assert c2["step"] == steps + 20 and c2["updates"] == c1["updates"] + 20
    # the resumed run trained from where it stopped: weights moved on from the first checkpoint
    w1, w2 = first["agent"]["wm.dynamics.initial_deter"], second["agent"]["wm.dynamics.initial_deter"]
    assert not torch.equal(w1, w2)
    log = rows(logdir)
    logged = [r["step"] for r in log]
    assert logged == sorted(logged) and logged[-1] == steps + 20 and steps in logged
    assert "wm/loss" in log[-1] and "perf/env_steps_per_s" in log[-1]
    if method == "dreamsac":
        assert "dyn/energy_drift" in log[-1] and "dyn/abs_delta_h" in log[-1]
    if env.startswith("fetch"):
        assert any("episode/success" in r for r in log)   # 50-step episodes finish here


def test_resume_restores_exact_state(tmp_path):
    """Loading a checkpoint gives the saved weights, optimiser moments, counters and RNG."""
    cfg = load_config(["tiny"], ["env.name=dmc:cartpole_swingup", "train.steps=150",
                                 "train.progress=false"])
    trainer = Trainer(cfg, tmp_path)
    trainer.run()
    saved = ckpt.load_checkpoint(tmp_path / "checkpoint.pt")
    again = Trainer(cfg, tmp_path, resume=True)
    for k, v in again.agent.state_dict().items():
        assert torch.equal(v, saved["agent"][k]), k
    assert again.step == 150 and again.updates == saved["counters"]["updates"]
    exp_avg = again.agent.wm_opt.state_dict()["state"][0]["exp_avg"]
    assert torch.equal(exp_avg, saved["optimizers"]["wm_opt"]["state"][0]["exp_avg"])
    assert torch.equal(torch.get_rng_state(), saved["rng"]["torch"])
    assert len(again.replay) == 151
    again.close()


def test_errors_for_corrupt_checkpoint_and_wrong_method(tmp_path):
    bad = tmp_path / "checkpoint.pt"
    bad.write_bytes(b"not a checkpoint")
    with pytest.raises(ckpt.CorruptCheckpoint, match="corrupt"):
        ckpt.load_checkpoint(bad)
    with pytest.raises(ValueError, match="unknown method 'dreamsax'.*dreamerv3"):
        load_and_build = load_config(["tiny"], ["method=dreamsax"])
        Trainer(load_and_build, tmp_path / "x")


def test_cli_refuses_to_overwrite_a_run_and_reports_config_errors(tmp_path, capsys):
    logdir = tmp_path / "run"
    run_cli("--env", "dmc:cartpole_swingup", "--logdir", str(logdir), "--set", "train.steps=20",
            "train.prefill=20")
    assert main(["train", "--preset", "tiny", "--env", "dmc:cartpole_swingup", "--logdir", str(logdir)]) == 2
    assert "already holds a run" in capsys.readouterr().err
    assert main(["train", "--logdir", str(tmp_path / "y"), "--set", "train.stepz=1"]) == 2
    assert "unknown config key 'train.stepz'" in capsys.readouterr().err
