"""`dreamsac collect` and `dreamsac fit`: fixed datasets, world models trained on them alone."""

import hashlib
import json

import numpy as np
import pytest
import torch

from dreamsac import checkpoint as ckpt
from dreamsac.cli import main

pytestmark = [pytest.mark.slow, pytest.mark.usefixtures("one_thread")]


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    out = tmp_path_factory.mktemp("data") / "pendulum"
    assert main(["collect", "--env", "probe:pendulum", "--out", str(out), "--episodes", "3", "--steps", "30",
                 "--seed", "1"]) == 0
    return out


def folder_digest(path):
    return {f.name: hashlib.sha256(f.read_bytes()).hexdigest() for f in sorted(path.iterdir())}


def test_collect_writes_episodes_with_the_true_state_and_never_mixes(data, capsys):
    files = sorted(data.glob("*.npz"))
    assert len(files) == 3
    ep = np.load(files[0])
    assert ep["image"].shape == (31, 64, 64, 3) and ep["image"].dtype == np.uint8
    assert ep["state"].shape == (31, 2) and ep["is_first"][0] and ep["is_last"][-1]
    assert not ep["action"][0].any() and np.abs(ep["action"][1:]).max() <= 1
    assert main(["collect", "--env", "probe:pendulum", "--out", str(data), "--episodes", "1"]) == 2
    assert "already holds episodes" in capsys.readouterr().err


@pytest.mark.parametrize("method", ["dreamerv3", "dreamsac"])
def test_fit_trains_the_world_model_alone_and_resumes(data, tmp_path, method):
    before = folder_digest(data)
    run = tmp_path / method
    assert main(["fit", "--data", str(data), "--env", "probe:pendulum", "--method", method, "--logdir", str(run),
                 "--preset", "tiny", "--set", "train.steps=6", "train.log_every=3", "threads=1"]) == 0
    first = ckpt.load_checkpoint(run / "checkpoint.pt")
    assert first["counters"]["updates"] == 6 and first["method"] == method
    torch.manual_seed(0)
    from dreamsac.agent import Agent
    from dreamsac.config import load_saved
    fresh = Agent({"image": (64, 64, 3)}, 1, load_saved(run / "config.yaml")).state_dict()
    moved = lambda prefix: any(not torch.equal(first["agent"][k], fresh[k]) for k in fresh if k.startswith(prefix))
    assert moved("wm.decoder") and moved("wm.encoder")
    assert not moved("ac.actor") and not moved("ac.critic")          # no actor-critic update
    assert main(["fit", "--logdir", str(run), "--resume", "--set", "train.steps=9"]) == 0
    assert ckpt.load_checkpoint(run / "checkpoint.pt")["counters"]["updates"] == 9
    steps = [json.loads(line)["step"] for line in (run / "metrics.jsonl").read_text().splitlines()]
    assert steps == [3, 6, 9]
    assert folder_digest(data) == before                              # the dataset is only read
