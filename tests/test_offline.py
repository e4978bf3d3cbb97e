"""`dreamsac collect` and `dreamsac fit`: fixed datasets, world models trained on them alone."""

import hashlib
import json
from pathlib import Path

import numpy as np
import pytest
import torch
import yaml

from dreamsac import checkpoint as ckpt
from dreamsac.cli import main
from dreamsac.config import load_config, load_saved

pytestmark = pytest.mark.usefixtures("one_thread")
slow = pytest.mark.slow                  # the tests that collect, fit or sweep (seconds to a minute each)


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    out = tmp_path_factory.mktemp("data") / "pendulum"
    assert main(["collect", "--env", "probe:pendulum", "--out", str(out), "--episodes", "3", "--steps", "30",
                 "--seed", "1"]) == 0
    return out


def folder_digest(path):
    return {f.name: hashlib.sha256(f.read_bytes()).hexdigest() for f in sorted(path.iterdir())}


@slow
def test_collect_writes_episodes_with_the_true_state_and_never_mixes(data, capsys):
    files = sorted(data.glob("*.npz"))
    assert len(files) == 3
    ep = np.load(files[0])
    assert ep["image"].shape == (31, 64, 64, 3) and ep["image"].dtype == np.uint8
    assert ep["state"].shape == (31, 2) and ep["is_first"][0] and ep["is_last"][-1]
    assert not ep["action"][0].any() and np.abs(ep["action"][1:]).max() <= 1
    assert main(["collect", "--env", "probe:pendulum", "--out", str(data), "--episodes", "1"]) == 2
    assert "already holds episodes" in capsys.readouterr().err


@slow
@pytest.mark.parametrize("env", ["probe:pendulum", "probe:spring?params=dm", "probe:two_body?radius=0.55,bg=grey"])
def test_collect_policy_zero_records_autonomous_energy_conserving_episodes(tmp_path, capsys, env):
    """--policy zero: every action is 0, the stored true state is the autonomous system's (the
    same env stepped with a = 0), its energy is conserved along each episode (to float32, the
    stored precision; the integrator's own drift is ~1e-9), and dataset.json records the policy,
    the env with its options and their resolved settings."""
    from dreamsac.envs import make_env

    out = tmp_path / "zero"
    assert main(["collect", "--env", env, "--out", str(out), "--episodes", "2", "--steps", "80", "--seed", "4",
                 "--size", "32", "--policy", "zero"]) == 0
    assert "(zero policy)" in capsys.readouterr().out
    meta = json.loads((out / "dataset.json").read_text())
    assert meta["policy"] == "zero" and meta["env"] == env and meta["seed"] == 4 and meta["steps"] == 162
    assert meta["env_kwargs"]["size"] == 32
    probe = make_env(env, seed=4, size=32).unwrapped
    assert meta["env_settings"] == probe.settings()
    for f in sorted(out.glob("*.npz")):
        ep = np.load(f)
        assert ep["image"].shape == (81, 32, 32, 3) and not ep["action"].any()
        q, p = ep["state"][:, :probe.dim].astype(np.float64), ep["state"][:, probe.dim:].astype(np.float64)
        energy = np.array([probe.energy(a, b) for a, b in zip(q, p)])
        assert np.abs(energy - energy[0]).max() < 1e-5 * max(1.0, abs(energy[0]))
        assert np.ptp(ep["state"], 0).max() > 0.05                                     # it moved
    env_ = make_env(env, seed=4, size=32)
    autonomous = {}
    for e in range(2):  # episode e starts from reset(seed + e) and is then stepped with a = 0
        _, info = env_.reset(seed=4 + e)
        states = [info["state"]] + [env_.step(np.zeros(env_.action_space.shape))[4]["state"] for _ in range(80)]
        autonomous[info["state"].astype(np.float32).tobytes()] = np.stack(states).astype(np.float32)
    for f in out.glob("*.npz"):
        state = np.load(f)["state"]
        np.testing.assert_array_equal(state, autonomous[state[0].tobytes()])


@slow
def test_a_32x32_dataset_fits_and_evaluates_with_every_method(tmp_path):
    """collect --size 32 (zero policy, the DM setting) + fit --set env.size=32 + evaluate, for
    DreamerV3, DreamSAC and the HGN reference (`--method hgn`: DreamSAC's parts with the hgn
    preset): the 32 x 32 option of the HGN comparison."""
    env, data = "probe:pendulum?params=dm", tmp_path / "d32"
    assert main(["collect", "--env", env, "--out", str(data), "--episodes", "2", "--steps", "70", "--size", "32",
                 "--policy", "zero"]) == 0
    for method in ("dreamerv3", "dreamsac", "hgn"):
        run = tmp_path / method
        assert main(["fit", "--data", str(data), "--env", env, "--method", method, "--logdir", str(run),
                     "--preset", "tiny", "--set", "env.size=32", "train.updates=2"]) == 0
        saved = load_saved(run / "config.yaml")
        assert saved.env.size == 32 and saved.env.name == env
        if method == "hgn":
            assert saved.method == "dreamsac" and saved.research.sysid.initial_encoder == "stacked"
        assert main(["evaluate", str(run), "--episodes", "1", "--max-steps", "50", "--horizons", "8", "--windows", "2",
                     "--no-tsne", "--view-states", "2", "--drift-steps", "10", "--vpt-steps", "10",
                     "--vpt-sequences", "1", "--h-drift-steps", "10"]) == 0
        metrics = json.loads((run / "eval" / "metrics.json").read_text())
        assert metrics["env"] == env and "8" in metrics["prediction"]["horizons"]
        # --policy auto: a fit on zero-action data is scored on zero-action episodes
        assert metrics["options"]["policy"] == "zero" and metrics["vpt"]["policy"] == "zero"


def test_evaluate_policy_auto_scores_a_fit_on_the_policy_of_its_data(tmp_path, capsys):
    """`evaluate --policy auto` (the default): zero for a fit whose dataset.json records the zero
    policy, random for a random-action dataset, a trained run (no offline.json), a moved dataset
    or an unreadable record."""
    from dreamsac.cli import _fitted_policy

    def fit_on(policy, name):
        data, run = tmp_path / f"data_{name}", tmp_path / f"run_{name}"
        data.mkdir(), run.mkdir()
        if policy is not None:
            (data / "dataset.json").write_text(json.dumps({"env": "probe:pendulum", "policy": policy}))
        (run / "offline.json").write_text(json.dumps({"data": str(data)}))
        return run

    assert _fitted_policy(fit_on("zero", "z")) == "zero"
    assert "zero-action data" in capsys.readouterr().out
    assert _fitted_policy(fit_on("random", "r")) == "random"
    assert _fitted_policy(fit_on("runs/p_sym", "a")) == "random"     # a run's policy: not zero
    assert _fitted_policy(fit_on(None, "n")) == "random"             # no dataset.json
    (tmp_path / "trained").mkdir()
    assert _fitted_policy(tmp_path / "trained") == "random"          # no offline.json
    bad = fit_on("zero", "b")
    (bad / "offline.json").write_text("not json")
    assert _fitted_policy(bad) == "random"


def test_collect_rejects_bad_probe_options_and_sizes_in_one_line(tmp_path, capsys):
    assert main(["collect", "--env", "probe:spring?radius=-1", "--out", str(tmp_path / "a"), "--episodes", "1"]) == 2
    err = capsys.readouterr().err.strip()
    assert "radius must be a number > 0" in err and "\n" not in err and not (tmp_path / "a").exists()
    with pytest.raises(SystemExit, match="power of two"):
        main(["collect", "--env", "probe:spring", "--out", str(tmp_path / "b"), "--size", "48"])


def test_collect_help_names_the_policies_and_the_probe_options(capsys):
    with pytest.raises(SystemExit):
        main(["collect", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    assert "zero (a = 0 every step" in text and "random (default" in text and "params=dm" in text
    assert "radius=" in text and "bg=" in text and "dataset.json" in text


@pytest.mark.parametrize("method", ["dreamerv3", "dreamsac"])
def test_the_learner_is_the_agents_world_model_and_optimiser_alone(method):
    """`fit` builds only what it trains: the same world model (class, keys, shapes) and
    world-model optimiser groups as an agent's, no actor-critic; its state loads into an agent."""
    from dreamsac.agent import Agent
    from dreamsac.offline import WorldModelLearner
    from dreamsac.runs import load_weights

    cfg = load_config(["tiny"], [f"method={method}", "threads=1"])
    torch.manual_seed(0)
    learner = WorldModelLearner({"image": (64, 64, 3)}, 1, cfg)
    agent = Agent({"image": (64, 64, 3)}, 1, cfg)
    assert type(learner.wm) is type(agent.wm) and set(learner.optimizers()) == {"wm_opt"}
    own = learner.state_dict()
    assert {k: v.shape for k, v in own.items()} == {k: v.shape for k, v in agent.state_dict().items()
                                                    if k.startswith("wm.")}
    groups = lambda opt: [(len(g["params"]), g["lr"]) for g in opt.param_groups]
    assert groups(learner.wm_opt) == groups(agent.wm_opt)
    assert sum(p.numel() for p in learner.parameters()) < sum(p.numel() for p in agent.parameters())
    load_weights(agent, own)                                           # a fit's checkpoint in an agent
    assert all(torch.equal(v, agent.state_dict()[k]) for k, v in own.items())


def test_fit_counts_train_updates_or_else_train_steps():
    """train.updates counts a fit's updates; 0 (the default, and what a run directory fitted
    before the key existed reads) falls back to train.steps; a negative value is one clear error."""
    from dreamsac.errors import ConfigError
    from dreamsac.offline import fit_updates

    assert fit_updates(load_config([], ["train.updates=5", "train.steps=9"])) == 5
    assert fit_updates(load_config([], ["train.steps=9"])) == 9
    with pytest.raises(ConfigError, match=r"'train.updates' must be >= 0"):
        fit_updates(load_config([], ["train.updates=-1"]))


@slow
@pytest.mark.parametrize("method", ["dreamerv3", "dreamsac"])
def test_fit_trains_the_world_model_alone_and_resumes(data, tmp_path, method):
    from dreamsac.agent import Agent
    from dreamsac.runs import load_run

    before = folder_digest(data)
    run = tmp_path / method
    assert main(["fit", "--data", str(data), "--env", "probe:pendulum", "--method", method, "--logdir", str(run),
                 "--preset", "tiny", "--set", "train.updates=6", "train.log_every=3", "threads=1"]) == 0
    first = ckpt.load_checkpoint(run / "checkpoint.pt")
    assert first["counters"]["updates"] == 6 and first["method"] == method
    assert all(k.startswith("wm.") for k in first["agent"]) and set(first["optimizers"]) == {"wm_opt"}
    torch.manual_seed(0)
    fresh = Agent({"image": (64, 64, 3)}, 1, load_saved(run / "config.yaml")).state_dict()
    assert set(first["agent"]) == {k for k in fresh if k.startswith("wm.")}
    moved = lambda prefix: any(not torch.equal(first["agent"][k], fresh[k]) for k in fresh if k.startswith(prefix))
    assert moved("wm.decoder") and moved("wm.encoder")
    _, agent, counters = load_run(run)                                # what `dreamsac evaluate` loads
    assert counters["updates"] == 6
    assert all(torch.equal(agent.state_dict()[k], v) for k, v in first["agent"].items())
    assert main(["fit", "--logdir", str(run), "--resume", "--set", "train.updates=9"]) == 0
    assert ckpt.load_checkpoint(run / "checkpoint.pt")["counters"]["updates"] == 9
    steps = [json.loads(line)["step"] for line in (run / "metrics.jsonl").read_text().splitlines()]
    assert steps == [3, 6, 9]
    assert folder_digest(data) == before                              # the dataset is only read


@slow
def test_a_run_fitted_before_train_updates_resumes_by_train_steps(data, tmp_path):
    """A run directory from before: config.yaml without train.updates, and a checkpoint of a
    whole agent (actor, critic and their optimisers). It still loads for evaluation, and a
    resume counts train.steps, loading the world model and its optimiser alone."""
    from dreamsac.agent import Agent
    from dreamsac.runs import load_run

    run = tmp_path / "old"
    assert main(["fit", "--data", str(data), "--env", "probe:pendulum", "--method", "dreamerv3", "--logdir",
                 str(run), "--preset", "tiny", "--set", "train.steps=4", "train.log_every=2", "threads=1"]) == 0
    saved = yaml.safe_load((run / "config.yaml").read_text())
    del saved["train"]["updates"]
    (run / "config.yaml").write_text(yaml.safe_dump(saved, sort_keys=False))
    state = ckpt.load_checkpoint(run / "checkpoint.pt")
    agent = Agent({"image": (64, 64, 3)}, 1, load_saved(run / "config.yaml"))
    agent.wm.load_state_dict({k[3:]: v for k, v in state["agent"].items()})
    agent.wm_opt.load_state_dict(state["optimizers"]["wm_opt"])
    state["agent"] = agent.state_dict()
    state["optimizers"] = {k: o.state_dict() for k, o in agent.optimizers().items()}
    assert any(k.startswith("ac.") for k in state["agent"]) and "actor_opt" in state["optimizers"]
    ckpt.save_rotating(run / "checkpoint.pt", state)
    load_run(run)                                                     # the whole agent loads as before
    assert main(["fit", "--logdir", str(run), "--resume", "--set", "train.steps=6"]) == 0
    after = ckpt.load_checkpoint(run / "checkpoint.pt")
    assert after["counters"]["updates"] == 6 and set(after["optimizers"]) == {"wm_opt"}
    assert [json.loads(x)["step"] for x in (run / "metrics.jsonl").read_text().splitlines()] == [2, 4, 6]


OFFLINE_GRID = """
name: tiny_probe
preset: [tiny]
set: [threads=1, train.progress=false, train.log_every=2]
tasks: [probe:pendulum]
seeds: [0]
phases: [collect, fit, evaluate, adapt]
collect: {episodes: 2, seed: 3, size: 64, steps: 70}
methods:
  DreamSAC: {method: dreamsac}
  DreamerV3: {method: dreamerv3}
fit: {set: [train.updates=4]}
evaluate: {args: [--episodes, 2, --max-steps, 40, --horizons, 4, 8, --windows, 2, --no-tsne, --vpt-steps, 10, --vpt-sequences, 2,
                  --h-drift-steps, 10]}
adapt:
  tasks: [probe:pendulum]
  variant: gravity
  methods: {DreamSAC: [finetune-h], DreamerV3: [finetune]}
  set: [train.updates=4, train.curve_every=2]
"""


@slow
def test_offline_sweep_collects_fits_evaluates_adapts_and_reports(tmp_path):
    """The probe study's pipeline end to end at toy size: one dataset per task shared by every
    method, fits of equal updates, evaluations, adaptations on the variant's data with their
    curves, and the probe report with its targets; a rerun skips everything."""
    from dreamsac.evaluation.probe_report import build_probe_report
    from dreamsac.sweep import expand, load_grid, run_sweep

    grid = tmp_path / "g.yaml"
    grid.write_text(OFFLINE_GRID)
    root = tmp_path / "sweep"
    jobs = {j.id: j for j in expand(load_grid(grid), root)}
    fit = jobs["probe_pendulum/DreamSAC/seed0/fit"]
    assert fit.deps == ["data/probe_pendulum"]
    assert fit.argv[fit.argv.index("--data") + 1] == str(root / "data" / "probe_pendulum")
    adapt = jobs["probe_pendulum/DreamSAC/seed0/adapt_gravity_finetune-h"]
    assert sorted(adapt.deps) == ["data/probe_pendulum_gravity", "probe_pendulum/DreamSAC/seed0/fit"]
    assert "probe_pendulum/DreamerV3/seed0/adapt_gravity_finetune-h" not in jobs   # only the listed modes
    lines = []
    res = run_sweep(grid, root, local=True, echo=lines.append)
    assert res["offline"] and not res["failed"] and not res["blocked"], "\n".join(lines)
    assert res["ran"] == len(jobs) == 8

    def gravity_of(folder):  # least squares g from dp/dt = -g sin q + a (m = l = 1, dt = 0.05)
        eps = [np.load(f) for f in sorted(folder.glob("*.npz"))]
        q = np.concatenate([(e["state"][1:, 0] + e["state"][:-1, 0]) / 2 for e in eps])
        dp = np.concatenate([np.diff(e["state"][:, 1]) / 0.05 - e["action"][1:, 0] for e in eps])
        return float(-(np.sin(q) @ dp) / (np.sin(q) @ np.sin(q)))

    g_test, g_train = gravity_of(root / "data" / "probe_pendulum_gravity"), gravity_of(root / "data" / "probe_pendulum")
    assert abs(g_train / 9.81 - 1) < 0.05 and abs(g_test / g_train / 1.5 - 1) < 0.05   # the variant's test split
    for label in ("DreamSAC", "DreamerV3"):
        run = root / "probe_pendulum" / label / "seed0"
        assert ckpt.load_checkpoint(run / "fit" / "checkpoint.pt")["counters"]["updates"] == 4
        assert "state_readout" in json.loads((run / "fit" / "eval" / "metrics.json").read_text())
        mode = "finetune-h" if label == "DreamSAC" else "finetune"
        rows = [json.loads(x) for x in (run / f"adapt_gravity_{mode}" / "curve.jsonl").read_text().splitlines()]
        assert [r["updates"] for r in rows] == [0, 2, 4]
        assert all(np.isfinite(r["foreground_mse_h16"]) and "state_rmse_h16" in r for r in rows)
        plan = json.loads((run / f"adapt_gravity_{mode}" / "adaptation.json").read_text())
        assert plan["mode"] == mode and plan["variant"] == "gravity" and plan["split"] == "test"
    res2 = run_sweep(grid, root, local=True, echo=lines.append)
    assert res2["ran"] == 0 and res2["skipped"] == 8
    summary = build_probe_report([root], tmp_path / "report")
    text = (tmp_path / "report" / "report.md").read_text()
    assert "probe:pendulum: open-loop prediction from 5 real frames" in text and "Pearson(H, E)" in text
    assert "One-step KL against the copy and mean priors" in text and "R² latent: momentum" in text and "gain over mean" in text and "kick R²" in text
    assert "updates to DreamerV3" in text and "fg MSE at end" in text and "<img" in (tmp_path / "report" / "report.html").read_text()
    names = {t["target"] for t in summary["targets"]}
    assert any("beats copy and mean frame" in n for n in names) and any("σ_H leapfrog" in n for n in names)
    by_name = {t["target"]: t for t in summary["targets"]}
    # evaluated at H = 4 and 8 only: the H = 16 targets are "not measured", never a verdict
    assert by_name["DreamerV3 beats copy and mean frame at H=16 on probe:pendulum (5 frame context)"]["met"] is None
    sigma = by_name["σ_H leapfrog below Euler on probe:pendulum (DreamSAC)"]
    e = json.loads((root / "probe_pendulum" / "DreamSAC" / "seed0" / "fit" / "eval" / "metrics.json").read_text())
    t8 = e["energy"]["table8"]
    assert sigma["met"] == (t8["leapfrog"]["sigma_h"] < t8["euler"]["sigma_h"])


STAGED_GRID = """
name: tiny_staged
preset: [tiny]
set: [threads=1, train.progress=false, train.log_every=2]
tasks: [probe:pendulum]
seeds: [0]
phases: [collect, fit, evaluate]
collect: {episodes: 2, seed: 3, size: 64, steps: 40}
methods:
  DreamSAC staged:
    method: dreamsac
    set: ["research.variants=[black_box]", train.updates=3]
    stages:
      - {mode: finetune-h, set: [train.updates=2, "research.variants=[black_box,latent_overshoot]",
                                 research.latent_overshoot.steps=4, research.latent_overshoot.starts=0]}
      - {mode: finetune, set: [train.updates=2, "research.variants=[black_box,latent_overshoot,overshoot]", research.overshoot.steps=4]}
evaluate: {args: [--episodes, 1, --max-steps, 30, --horizons, 4, --windows, 1, --no-tsne, --vpt-steps, 10, --vpt-sequences, 1,
                  --h-drift-steps, 10]}
"""


@slow
def test_offline_sweep_fits_a_method_in_stages(tmp_path):
    """A staged method (7r's recipe): each stage is `fit --from` the previous stage on the same
    dataset with its own mode and overrides; only the last stage is the method's fit, evaluated
    and reported, and a stage that is not a mapping with a valid mode is refused in one line."""
    from dreamsac.errors import ConfigError
    from dreamsac.evaluation.probe_report import build_probe_report
    from dreamsac.sweep import expand, load_grid, run_sweep

    grid = tmp_path / "g.yaml"
    grid.write_text(STAGED_GRID)
    root = tmp_path / "sweep"
    jobs = {j.id: j for j in expand(load_grid(grid), root)}
    base = "probe_pendulum/DreamSAC_staged/seed0/"
    assert sorted(jobs) == ["data/probe_pendulum", base + "fit", base + "fit_stage1", base + "fit_stage2",
                            base + "fit_stage2/eval"]
    s1, s2 = jobs[base + "fit_stage1"], jobs[base + "fit_stage2"]
    assert s1.deps == [base + "fit"] and s2.deps == [base + "fit_stage1"]
    assert s2.argv[s2.argv.index("--from") + 1] == str(root / base / "fit_stage1")
    assert s2.argv[s2.argv.index("--data") + 1] == str(root / "data" / "probe_pendulum")
    res = run_sweep(grid, root, local=True, echo=(lines := []).append)
    assert res["offline"] and not res["failed"] and res["ran"] == len(jobs), "\n".join(lines)
    for k, (mode, source) in enumerate([("finetune-h", "fit"), ("finetune", "fit_stage1")], 1):
        run = root / base / f"fit_stage{k}"
        assert ckpt.load_checkpoint(run / "checkpoint.pt")["counters"]["updates"] == 2
        plan = json.loads((run / "adaptation.json").read_text())
        assert plan["mode"] == mode and Path(plan["source"]).parent == root / base / source
        cfg = yaml.safe_load((run / "config.yaml").read_text())
        assert cfg["research"]["variants"][:2] == ["black_box", "latent_overshoot"]
        assert cfg["research"]["latent_overshoot"]["steps"] == 4 and cfg["research"]["latent_overshoot"]["starts"] == 0
    assert "overshoot" in cfg["research"]["variants"] and cfg["research"]["overshoot"]["steps"] == 4   # the last stage's own
    assert not (root / base / "fit" / "eval").exists() and not (root / base / "fit_stage1" / "eval").exists()
    summary = build_probe_report([root], tmp_path / "report")
    text = (tmp_path / "report" / "report.md").read_text()
    assert "DreamSAC staged" in text and summary is not None
    for bad in ("[finetune]", "{mode: train}", "{mode: finetune, lr: 1}"):
        grid.write_text(STAGED_GRID.replace('{mode: finetune, set: [train.updates=2, "research.variants=[black_box,latent_overshoot,overshoot]", research.overshoot.steps=4]}', bad))
        with pytest.raises(ConfigError, match="stages\\[1\\]"):
            load_grid(grid)


@slow
def test_collect_leaves_no_partial_dataset(tmp_path, monkeypatch):
    """A collection that dies half way leaves nothing under --out, and the next one starts clean."""
    from dreamsac import offline

    out = tmp_path / "d"
    calls = {"n": 0}
    real = offline.Replay.add

    def dying_add(self, step):
        calls["n"] += 1
        if calls["n"] == 50:
            raise KeyboardInterrupt
        return real(self, step)

    monkeypatch.setattr(offline.Replay, "add", dying_add)
    with pytest.raises(KeyboardInterrupt):
        offline.collect("probe:spring", out, episodes=3, steps=30)
    assert not out.exists() or not any(out.glob("*.npz"))
    monkeypatch.setattr(offline.Replay, "add", real)
    res = offline.collect("probe:spring", out, episodes=3, steps=30)
    assert res["steps"] == 93 and len(list(out.glob("*.npz"))) == 3
    assert not (tmp_path / "d.partial").exists()


def test_a_resumed_fit_keeps_only_the_curve_rows_up_to_its_checkpoint(tmp_path):
    from dreamsac.offline import _trim_curve

    f = tmp_path / "curve.jsonl"
    f.write_text("".join(json.dumps({"updates": u, "x": u}) + "\n" for u in (0, 2, 4, 6)) + '{"updates": 8, "x"')
    _trim_curve(f, 4)
    assert [json.loads(x)["updates"] for x in f.read_text().splitlines()] == [0, 2, 4]
    _trim_curve(f, -1)                                   # a fresh fit: no rows survive
    assert f.read_text() == ""


@slow
def test_a_fit_with_a_curve_resumes_without_repeating_rows(data, tmp_path):
    run = tmp_path / "curve"
    common = ["--set", "train.log_every=2", "threads=1"]
    assert main(["fit", "--data", str(data), "--env", "probe:pendulum", "--method", "dreamerv3", "--logdir", str(run),
                 "--preset", "tiny", *common, "train.updates=4", "train.curve_every=2"]) == 0
    assert main(["fit", "--logdir", str(run), "--resume", "--set", "train.updates=8"]) == 0
    rows = [json.loads(x) for x in (run / "curve.jsonl").read_text().splitlines()]
    assert [r["updates"] for r in rows] == [0, 2, 4, 6, 8]
    assert all(np.isfinite(r["position_error_h16"]) for r in rows)
