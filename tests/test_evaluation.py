"""dreamsac evaluate / report / sweep: metrics against hand computations, reports from real tiny
runs (opened in a headless browser), and the sweep runner on a two-job grid."""

import json
import math
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch

from dreamsac.agent import Agent
from dreamsac.cli import main
from dreamsac.config import load_config
from dreamsac.evaluation import metrics as M

COMMON = ["--preset", "tiny", "--set", "train.progress=false", "train.log_every=50", "threads=1"]


# --- metrics -------------------------------------------------------------------------------

def test_open_loop_mse_matches_a_hand_computation(one_thread):
    torch.manual_seed(0)
    cfg = load_config(["tiny"], ["method=dreamerv3"])
    agent = Agent({"image": (64, 64, 3)}, 2, cfg).eval()
    wm = agent.wm
    rng = np.random.default_rng(0)
    obs0 = {"image": torch.as_tensor(rng.integers(0, 256, (3, 64, 64, 3), dtype=np.uint8))}
    actions = torch.as_tensor(rng.uniform(-1, 1, (3, 4, 2)).astype(np.float32))
    truth = rng.integers(0, 256, (3, 4, 64, 64, 3), dtype=np.uint8)
    pred = M.open_loop(wm, obs0, actions)                                  # (3, 4, 64, 64, 3)
    with torch.no_grad():                                                  # the same steps by hand
        embed = wm.embed({"image": obs0["image"][:, None]})[:, 0]
        post, _ = wm.dynamics.obs_step(wm.dynamics.initial(3), torch.zeros(3, 2), embed, torch.ones(3, dtype=torch.bool))
        state = {**post, "stoch": wm.dynamics.sample(post["logits"], mode=True)}
        for t in range(4):
            state = wm.dynamics.img_step(state, actions[:, t], mode=True)
            torch.testing.assert_close(pred[:, t], wm.decoder(wm.dynamics.feat(state)).clamp(0, 1))
    curve, mean = M.prediction_mse(pred, torch.as_tensor(truth))
    p, y = pred.double().numpy(), truth.astype(np.float64) / 255.0
    hand = [np.mean([(p[b, t, i, j, c] - y[b, t, i, j, c]) ** 2 for b in range(3) for i in range(0, 64)
                     for j in range(0, 64, 7) for c in range(3)]) for t in range(4)]   # every 7th column
    sub = ((p - y) ** 2)[:, :, :, ::7].mean((0, 2, 3, 4))
    np.testing.assert_allclose(hand, sub, rtol=1e-9)                         # the loop is the formula
    np.testing.assert_allclose(curve, ((p - y) ** 2).mean((0, 2, 3, 4)), rtol=1e-5)
    assert mean == pytest.approx(float(((p - y) ** 2).mean()), rel=1e-5)


@pytest.mark.parametrize("train,imag", [("euler", "leapfrog"), ("leapfrog", "euler"), ("euler", "symplectic_euler")])
def test_open_loop_steps_the_prior_with_the_imagination_integrator(train, imag, integrator_calls, tmp_path, one_thread):
    """docs/evaluation.md's table: the open loop (`metrics.open_loop`, and through it `dreamsac
    evaluate`'s prediction scores) rolls the prior H steps with dreamsac.imag_integrator; only
    the filter that reads the observed frame(s) uses dreamsac.train_integrator, once per frame.
    The energy table names its integrator, and then every step uses that one. Counted by spies on
    the integrators the model calls; swapping the two keys swaps the counts."""
    from dreamsac.evaluation import evaluate as E

    torch.manual_seed(0)
    cfg = load_config(["tiny"], ["method=dreamsac", f"dreamsac.train_integrator={train}",
                                 f"dreamsac.imag_integrator={imag}"])
    wm = Agent({"image": (64, 64, 3)}, 2, cfg).eval().wm
    rng = np.random.default_rng(0)
    B, H, C = 2, 4, 3
    obs0 = {"image": torch.as_tensor(rng.integers(0, 256, (B, 64, 64, 3), dtype=np.uint8))}
    actions = torch.as_tensor(rng.uniform(-1, 1, (B, H, 2)).astype(np.float32))
    context = {"obs": {"image": torch.as_tensor(rng.integers(0, 256, (B, C, 64, 64, 3), dtype=np.uint8))},
               "prev_actions": torch.as_tensor(rng.uniform(-1, 1, (B, C, 2)).astype(np.float32))}
    calls = integrator_calls
    M.open_loop(wm, obs0, actions)
    assert calls == {train: 1, imag: H}                     # one observed frame, H prior steps
    calls.clear()
    M.open_loop(wm, obs0, actions, context=context)
    assert calls == {train: C, imag: H}                     # C context frames, H prior steps
    calls.clear()
    M.open_loop(wm, obs0, actions, integrator=train)        # energy.table8 names each integrator
    assert calls == {train: 1 + H}
    calls.clear()
    start = M.first_frame(wm, obs0)
    calls.clear()
    M.energy_rollout(wm, start, torch.zeros(B, 6, 2), train)
    assert calls == {train: 6}
    calls.clear()
    win = {"obs0": {"image": obs0["image"].numpy()}, "actions": actions.numpy(),
           "truth": rng.integers(0, 256, (B, H, 64, 64, 3), dtype=np.uint8),
           "context": {"obs": {"image": context["obs"]["image"].numpy()},
                       "prev_actions": context["prev_actions"].numpy()}}
    frames = win["truth"].reshape(-1, 64, 64, 3)
    E.evaluate_prediction(wm, win, (H,), tmp_path, 1, frames)                   # `prediction`
    assert calls == {train: 1, imag: H}
    calls.clear()
    E.evaluate_prediction(wm, win, (H,), tmp_path, 1, frames, use_context=True)  # `prediction_context`
    assert calls == {train: C, imag: H}


def test_energy_drift_of_a_synthetic_sequence():
    energies = torch.tensor([[1.0, 5.0], [2.0, 5.0], [3.0, 5.0], [4.0, 5.0]])  # (T=4, B=2)
    # rollout 0: std of 1..4 (unbiased) = sqrt(5/3); rollout 1: constant
    assert M.energy_drift(energies) == pytest.approx(np.sqrt(5 / 3) / 2)
    assert M.energy_drift(torch.full((100, 3), 7.0)) == 0.0


def test_invariance_score_and_pearson():
    z = torch.zeros(3, 4, 2)
    z[:, :, 0] = torch.arange(3.0)[:, None]          # the state moves the latent, the view does not
    assert M.invariance(z)["ratio"] == 0.0
    z[:, :, 1] = torch.arange(4.0)[None, :] * 10     # now the view dominates
    assert M.invariance(z)["ratio"] > 1.0
    x = np.arange(10.0)
    assert M.pearson(x, 3 * x + 1) == pytest.approx(1.0) and M.pearson(x, -x) == pytest.approx(-1.0)


# --- evaluate and report on real tiny runs --------------------------------------------------

@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """Two seeds of a tiny DreamerV3 run and one tiny DreamSAC pretraining on the probe, evaluated."""
    root = tmp_path_factory.mktemp("runs")
    for seed in (0, 1):
        assert main(["train", "--method", "dreamerv3", "--env", "probe:pendulum", "--seed", str(seed),
                     "--logdir", str(root / f"v3_{seed}"), *COMMON, "train.steps=120", "train.prefill=100", "train.eval_every=60",
                     "env.time_limit=60"]) == 0
    assert main(["pretrain", "--explore", "random", "--method", "dreamsac", "--env", "probe:pendulum",
                 "--logdir", str(root / "sac"), *COMMON, "train.steps=110", "train.prefill=100",
                 "env.time_limit=60"]) == 0
    args = ["--episodes", "2", "--max-steps", "40", "--windows", "4", "--horizons", "4", "16",
            "--drift-steps", "12", "--view-states", "3", "--vpt-steps", "70", "--vpt-sequences", "3",
            "--h-drift-steps", "20"]
    assert main(["evaluate", str(root / "v3_0"), str(root / "v3_1"), str(root / "sac"), *args]) == 0
    return root


@pytest.mark.slow
def test_evaluate_writes_every_applicable_metric(runs):
    sac = json.loads((runs / "sac" / "eval" / "metrics.json").read_text())
    assert set(sac["prediction"]["horizons"]) == {"4", "16"} and len(sac["prediction"]["curve"]) == 16
    curve = np.array(sac["prediction"]["curve"])
    assert sac["prediction"]["horizons"]["4"] == pytest.approx(curve[:4].mean())
    pred = sac["prediction"]  # blur-proof scores and the references every model must beat
    for scores in (pred, pred["references"]["copy"], pred["references"]["mean_frame"]):
        assert set(scores["foreground_mse"]) == {"4", "16"} and set(scores["position_error"]) == {"4", "16"}
        assert all(0 <= v <= 1 for v in scores["position_lost"].values())
    copy = pred["references"]["copy"]
    assert copy["position_error"]["4"] < pred["references"]["mean_frame"]["position_error"]["4"]
    assert copy["position_lost"]["16"] == 0                       # a real frame always shows the bob
    held = pred["references"]["mean_position"]                    # the bob held at its mean position
    assert set(held) == {"position_error", "position_lost", "position_error_found", "curves"}
    assert held["position_lost"]["16"] == 0
    # with nothing lost, the found bodies' error is the error; the mean frame loses every bob
    assert held["position_error_found"]["16"] == pytest.approx(held["position_error"]["16"])
    assert copy["position_error_found"]["16"] == pytest.approx(copy["position_error"]["16"])
    assert math.isnan(pred["references"]["mean_frame"]["position_error_found"]["16"])
    assert 0 < held["position_error"]["16"] < pred["references"]["mean_frame"]["position_error"]["16"]
    assert copy["position_error"]["4"] < held["position_error"]["4"]
    for res in (sac, json.loads((runs / "v3_0" / "eval" / "metrics.json").read_text())):
        ro = res["state_readout"]                                 # both methods: a linear probe of (pos, p)
        assert set(ro) >= {"model", "copy", "mean"} and all(v["16"] >= 0 for v in (ro["model"], ro["copy"], ro["mean"]))
        assert len(ro["model"]["curve"]) == 16 and ro["copy"]["curve"][0] < ro["copy"]["curve"][-1]
        one = res["one_step"]                                     # the one-step prior against "copy"
        assert one["kl"]["gain"] == pytest.approx(one["kl"]["copy"] - one["kl"]["model"])
        assert one["kl"]["model"] >= 0 and one["kl"]["copy"] >= 0 and one["steps"] > 0
        assert one["kl"]["mean"] >= 0 and one["kl"]["gain_over_mean"] == pytest.approx(one["kl"]["mean"] - one["kl"]["model"])
        assert set(one["readout_r2"]) == {"latent", "deter"}
        if res is sac:                                            # a Hamiltonian prior: its kick and drift
            flow = one["flow"]
            assert min(flow["kick"], flow["drift"], flow["observed_dq"], flow["observed_dp"]) > 0
            assert flow["drift_share"] == pytest.approx(flow["drift"] / flow["observed_dq"])
            assert flow["kick_share"] == pytest.approx(flow["kick"] / flow["observed_dp"])
            assert flow["drift_r2"] <= 1 and flow["kick_r2"] <= 1
        else:
            assert "flow" not in one
        assert all(set(v) == {"position", "momentum"} and max(v.values()) <= 1 for v in one["readout_r2"].values())
    ctx = sac["prediction_context"]                               # probes: also after 5 real frames
    assert ctx["context"] == 5 and set(ctx["foreground_mse"]) == {"4", "16"}
    assert ctx["references"]["copy"] == pred["references"]["copy"]   # the same windows
    assert (runs / "sac" / "eval" / "context_prediction.png").exists()
    table8 = sac["energy"]["table8"]
    assert set(table8) == {"euler", "leapfrog"} and all(v["sigma_h"] >= 0 for v in table8.values())
    assert len(sac["energy"]["h_curves"]["zero action, leapfrog"]) == 13
    assert -1 <= sac["probe"]["pearson"] <= 1 and sac["probe"]["frames"] == 2 * 41
    assert sac["invariance"]["states"] == 3 and sac["invariance"]["ratio"] > 0
    for name in ("prediction.png", "mse_curve.png", "energy.png", "views.png", "probe_energy.png"):
        assert (runs / "sac" / "eval" / name).stat().st_size > 500
    v3 = json.loads((runs / "v3_0" / "eval" / "metrics.json").read_text())
    assert "energy" not in v3 and "probe" not in v3
    # issue 41: VPT on long episodes of its own (70 steps, past the runs' env.time_limit of 60),
    # the relative H drift (DreamSAC only) and the polynomial read-out (both methods)
    assert sac["probe"]["states"].startswith("filtered")
    assert 0 <= sac["probe"]["energy_within_share"] <= 1 and sac["probe"]["episodes"] == 2
    assert 0 <= sac["probe"]["references"]["random_direction"]["median_abs"] <= 1
    for res in (sac, v3):
        vpt = res["vpt"]
        assert vpt["cap"] == vpt["requested_steps"] == 70 and vpt["sequences"] == 3 and vpt["context"] == 5
        assert vpt["episode_steps"] == 74 and vpt["threshold"] == 0.025 and 0 < vpt["truth_mean_sq"] < 1
        for scores in (vpt["model"], *vpt["references"].values()):
            assert 0 <= scores["q25"] <= scores["median"] <= scores["q75"] <= 70
            assert scores["iqr"] == pytest.approx(scores["q75"] - scores["q25"]) and len(scores["per_sequence"]) == 3
        assert set(vpt["references"]) == {"copy", "mean_frame"} and len(vpt["e_median_curve"]["model"]) == 70
        poly = res["poly_readout"]
        assert poly["degree"] == 3 and set(poly["degree_1"]) >= {"position", "momentum"}
        assert poly["position"] <= 1 and poly["momentum"] <= 1 and poly["features"] <= poly["fit_rows"] // 2
        assert poly["fit_rows"] == poly["test_rows"] == 41
        refs = poly["references"]
        assert refs["pixels"]["frames"] == 5 and refs["pixels"]["position"] <= 1
        assert refs["noise"]["position"] < 0.2 and refs["noise"]["momentum"] < 0.2   # noise reads nothing out
    drift = sac["h_drift"]
    assert drift["steps"] == 20 and drift["starts"] == 4 and drift["spread"] > 0
    assert drift["ratio"] == pytest.approx(drift["drift"] / drift["spread"])
    assert "h_drift" not in v3 and any("h_drift skipped" in n for n in v3["notes"])
    assert (runs / "sac" / "eval" / "vpt_error.png").stat().st_size > 500
    assert any("no Hamiltonian" in n for n in v3["notes"]) and any("no learned H" in n for n in v3["notes"])
    # fixed seed: both seeds of a task are scored on the same episodes -> the same truth frames
    v3b = json.loads((runs / "v3_1" / "eval" / "metrics.json").read_text())
    assert v3["options"] == v3b["options"]


@pytest.mark.slow
def test_evaluate_set_steps_the_model_differently_and_keeps_the_runs_own_eval(runs, capsys):
    sac = runs / "sac"
    before = (sac / "eval" / "metrics.json").read_bytes()
    args = ["--episodes", "2", "--max-steps", "40", "--windows", "4", "--horizons", "4", "16",
            "--drift-steps", "12", "--view-states", "3", "--no-tsne", "--vpt-steps", "20", "--vpt-sequences", "2",
            "--h-drift-steps", "10"]
    assert main(["evaluate", str(sac), *args, "--set", "dreamsac.imag_integrator=euler"]) == 0
    assert (sac / "eval" / "metrics.json").read_bytes() == before     # the run's own evaluation is kept
    euler = json.loads((sac / "eval_dreamsac.imag_integrator_euler" / "metrics.json").read_text())
    leapfrog = json.loads(before)
    assert euler["options"]["overrides"] == ["dreamsac.imag_integrator=euler"]
    # the open loop is now Euler's; the Euler-vs-leapfrog energy table names its integrators itself
    assert euler["prediction"]["curve"] != leapfrog["prediction"]["curve"]
    assert euler["energy"]["table8"] == leapfrog["energy"]["table8"]
    # anything that is part of what was trained is refused in one line, naming what may change
    assert main(["evaluate", str(sac), *args, "--set", "model.deter=8"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "model.deter" in err[0] and "dreamsac.imag_integrator" in err[0]
    assert main(["evaluate", str(sac), *args, "--name", "../x", "--set", "dreamsac.dt=0.5"]) == 0
    assert (sac / "eval_x" / "metrics.json").exists() and not (runs / "x").exists()   # a safe folder name


@pytest.mark.slow
def test_report_tables_from_real_runs(runs, tmp_path):
    out = tmp_path / "report"
    assert main(["report", str(runs), "--out", str(out)]) == 0
    md = (out / "report.md").read_text()
    summary = json.loads((out / "summary.json").read_text())
    by_path = {Path(r["path"]).name: r for r in summary["runs"]}
    assert by_path["v3_0"]["label"] == "DreamerV3+Policy" and by_path["sac"]["label"] == "DreamSAC+Random"
    assert by_path["sac"]["phase"] == "pretrain" and by_path["v3_0"]["phase"] == "train"
    # Table 1: the mean +- std over the two seeds, from their metrics.json files
    vals = [json.loads((runs / f"v3_{s}" / "eval" / "metrics.json").read_text())["prediction"]["horizons"]["4"]
            for s in (0, 1)]
    cell = f"{np.mean(vals):.4f} ± {np.std(vals):.4f}"
    row = next(line for line in md.splitlines() if line.startswith("| probe:pendulum | – | 4 |"))
    assert cell in row
    assert "Table 8" in md and "| probe:pendulum | – | DreamSAC+Random | leapfrog |" in md
    # Table 1b: blur-proof scores beside the copy and mean-frame references
    sac = json.loads((runs / "sac" / "eval" / "metrics.json").read_text())["prediction"]
    pos = next(line for line in md.splitlines() if line.startswith("| probe:pendulum | – | 4 | position error |"))
    assert f"{sac['references']['copy']['position_error']['4']:.4f}" in pos
    # Table 3 (ID reward): the final evaluation returns of the two seeds
    returns = [r["final_return"] for r in summary["runs"] if r["label"] == "DreamerV3+Policy"]
    assert len(returns) == 2 and all(r is not None for r in returns)
    assert f"{np.mean(returns):.1f} ± {np.std(returns):.1f}" in md
    # best in bold: with one DreamerV3 and one DreamSAC column the lower MSE is bold
    assert "**" in row
    page = (out / "report.html").read_text()
    assert page.count("<table>") >= 3 and page.count("data:image/png;base64,") >= 3


def _chrome():
    for name in ("chromium", "chromium-browser", "google-chrome"):
        if shutil.which(name):
            return shutil.which(name)
    return None


@pytest.mark.slow
@pytest.mark.skipif(_chrome() is None or shutil.which("chromedriver") is None,
                    reason="needs chromium and chromedriver (scripts/setup.sh installs them as root)")
def test_report_page_renders_in_a_headless_browser(runs, tmp_path):
    selenium = pytest.importorskip("selenium")
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    del selenium
    out = tmp_path / "report"
    assert main(["report", str(runs), "--out", str(out)]) == 0
    options = webdriver.ChromeOptions()
    options.binary_location = _chrome()
    for flag in ("--headless=new", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage"):
        options.add_argument(flag)
    driver = webdriver.Chrome(service=Service(shutil.which("chromedriver")), options=options)
    try:
        driver.get((out / "report.html").resolve().as_uri())
        tables = driver.execute_script("return document.querySelectorAll('table').length")
        cells = driver.execute_script("return Array.from(document.querySelectorAll('td')).map(t => t.innerText)")
        images = driver.execute_script(
            "return Array.from(document.images).map(i => [i.complete, i.naturalWidth, i.getBoundingClientRect().width])")
    finally:
        driver.quit()
    assert tables >= 3
    assert any("±" in c for c in cells)
    assert len(images) >= 3 and all(done and w > 0 and shown > 0 for done, w, shown in images)


# --- sweep -----------------------------------------------------------------------------------

GRID = """
name: two
tasks: [probe:pendulum]
seeds: [0]
phases: [train]
preset: [tiny]
set: [train.progress=false, threads=1, train.steps=110, train.prefill=100, env.time_limit=50]
methods:
  Good: {method: dreamerv3}
  Broken: {method: dreamerv3, set: [model.no_such_key=1]}
"""


def _sweep(grid, root, local=True):
    from dreamsac.sweep import run_sweep

    lines = []
    res = run_sweep(grid, root, local=local, echo=lines.append)
    return res, "\n".join(lines)


@pytest.mark.slow
@pytest.mark.parametrize("local", [True, False], ids=["local", "ray"])
def test_sweep_two_jobs_one_failing_and_skip_on_rerun(tmp_path, local):
    if not local:
        pytest.importorskip("ray")
    grid = tmp_path / "two.yaml"
    grid.write_text(GRID)
    root = tmp_path / "sweep"
    res, out = _sweep(grid, root, local)
    assert res["jobs"] == 2 and res["ran"] == 2 and len(res["failed"]) == 1
    failed = res["failed"][0]
    assert "Broken" in failed["job"] and failed["rc"] == 2
    assert "no_such_key" in Path(failed["log"]).read_text() and "FAILED" in out and "no_such_key" in out
    good = root / "probe_pendulum" / "Good" / "seed0" / "train_id"
    assert (good / "checkpoint.pt").exists()
    assert json.loads((good / "job.json").read_text())["label"] == "Good"
    if not local:
        return                                       # rerun logic is the same code path: tested locally
    stamp = (good / "checkpoint.pt").stat().st_mtime_ns
    res2, out2 = _sweep(grid, root, local)           # rerun: the done job is skipped, the failed retried
    assert res2["skipped"] == 1 and res2["ran"] == 1 and len(res2["failed"]) == 1
    assert (good / "checkpoint.pt").stat().st_mtime_ns == stamp
    assert "1 already done" in out2


def test_sweep_grid_errors_and_dependencies(tmp_path):
    from dreamsac.sweep import expand, find_grid, load_grid

    bad = tmp_path / "bad.yaml"
    bad.write_text("tasks: [dmc:walker_walk]\nseeds: [0]\nmethods: {A: {method: dreamsac}}\nwho: 1\n")
    with pytest.raises(ValueError, match="unknown grid keys"):
        load_grid(bad)
    with pytest.raises(FileNotFoundError, match="shipped grids: probe, probe_staged, probe_sysid, small, table1"):
        find_grid("nope")
    jobs = {j.id: j for j in expand(load_grid(find_grid("table2")), tmp_path)}
    ft = jobs["dmc_reacher_hard/DreamSAC_0-shot/seed0/finetune_view"]
    assert ft.deps == ["dmc_reacher_hard/DreamSAC/seed0/pretrain_view"]       # shared pretraining
    assert "zero-shot" in ft.argv and "--variant" in ft.argv
    assert not any("walker_walk" in j and "friction" in j for j in jobs)       # only the grid's variants
    assert "dmc_walker_walk/DreamerV3_Policy/seed0/train_gravity" in jobs
    for name in ("small", "table1", "table3", "table4", "probe"):
        assert expand(load_grid(find_grid(name)), tmp_path)


def test_flow_r2_is_one_for_the_seen_change_and_zero_for_its_mean():
    """flow_r2 scores the q and p halves of each slot apart: the seen change itself scores 1,
    the mean change 0, and a prior that gets only the q half right scores 1 and <= 0."""
    from dreamsac.evaluation.evaluate import flow_r2
    seen = torch.randn(50, 3, 2, 4)                                          # (S, N, [q, p], D)
    flat = lambda x: x.reshape(50, -1)
    assert flow_r2(flat(seen), flat(seen), 3) == pytest.approx({"drift_r2": 1.0, "kick_r2": 1.0})
    mean = seen.mean(0, keepdim=True).expand_as(seen)
    assert flow_r2(flat(mean), flat(seen), 3) == pytest.approx({"drift_r2": 0.0, "kick_r2": 0.0}, abs=1e-6)
    half = torch.stack([seen[:, :, 0], torch.zeros_like(seen[:, :, 1])], 2)
    r2 = flow_r2(flat(half), flat(seen), 3)
    assert r2["drift_r2"] == pytest.approx(1.0) and r2["kick_r2"] <= 0


# --- issue 41: VPT, the relative H drift, the polynomial read-out ---------------------------

def test_relative_energy_drift_of_a_synthetic_sequence():
    energies = torch.tensor([[1.0, 5.0, 9.0], [2.0, 5.0, 9.0], [3.0, 5.0, 9.0]])   # (T+1=3, B=3)
    d = M.relative_energy_drift(energies)
    # drift: std over time (unbiased) = 1, 0, 0 -> mean 1/3; spread: std of H_0 = 1, 5, 9 -> 4
    assert d["drift"] == pytest.approx(1 / 3) and d["spread"] == pytest.approx(4.0)
    assert d["ratio"] == pytest.approx(1 / 12)
    assert d["end_change"] == pytest.approx(2 / 3) and d["end_ratio"] == pytest.approx(1 / 6)
    assert math.isnan(M.relative_energy_drift(torch.ones(4, 3))["ratio"])       # no spread: no ratio


def test_polynomial_features_are_scikit_learns():
    sklearn = pytest.importorskip("sklearn.preprocessing")
    x = np.random.default_rng(0).normal(size=(7, 4))
    for degree in (1, 2, 3):
        ours = M.polynomial_features(x, degree)
        np.testing.assert_allclose(ours, sklearn.PolynomialFeatures(degree, include_bias=False).fit_transform(x))
        assert ours.shape[1] == M.n_polynomial_features(4, degree)


def test_poly_readout_recovers_a_nonlinear_target_that_a_linear_one_cannot():
    """A 24-d latent that embeds a 3-d state linearly (plus noise); the targets are s0^2 and
    s1 s2: held-out R^2 ~ 1 at degree 2 or 3, ~ 0 at degree 1. Capped at 16 PCA dimensions and at
    `max_features` monomials."""
    rng = np.random.default_rng(0)
    s = rng.normal(size=(1200, 3))
    x = s @ rng.normal(size=(3, 24)) + 0.01 * rng.normal(size=(1200, 24))
    y = np.stack([s[:, 0] ** 2, s[:, 1] * s[:, 2]], 1)
    groups = np.repeat(np.arange(4), 200)[:800]
    fit, test = slice(0, 800), slice(800, None)
    r2 = {}
    for degree in (1, 2, 3):
        pred, info = M.poly_readout(x[fit], y[fit], x[test], degree, groups=groups)
        r2[degree] = M.r_squared(pred, y[test])
        assert info["pca_dims"] <= 16 and info["features"] == M.n_polynomial_features(info["pca_dims"], degree)
        assert info["features"] <= 400 and info["fit_rows"] == 800 and info["test_rows"] == 400   # <= rows / 2
    assert r2[2] > 0.95 and r2[3] > 0.95 and r2[1] < 0.1
    _, info = M.poly_readout(x[fit], y[fit], x[test], 5, max_features=500)
    assert info["features"] <= 500 and info["pca_dims"] < 16 and info["pca_variance"] > 0.99
    # far outside the fit range a cubic explodes; its inputs are clipped to that range instead
    far = np.concatenate([x[test], 20 * x[test]])
    pred, info = M.poly_readout(x[fit], y[fit], far, 3, groups=groups)
    assert info["test_clipped"] == pytest.approx(0.5, abs=0.05) and np.abs(pred).max() < 3 * np.abs(y[fit]).max()
    lin, _ = M.poly_readout(x[fit], s[fit, :1], far, 1, groups=groups)       # a linear read-out is not clipped
    np.testing.assert_allclose(lin[400:], 20 * lin[:400], rtol=0.05, atol=0.05)


def test_trivial_energy_and_readout_references_rank_below_a_good_answer():
    """The references `evaluate_probe` and `evaluate_poly_readout` report beside a model:
    a latent with E along one direction gets |Pearson| 1 there, while random directions of it
    get little (many episodes) or a lot (few episodes of one energy each: why the reference is
    needed); one energy per group has no within-group variance; the stacked-pixel latent holds
    the frames up to t, the first repeated."""
    rng = np.random.default_rng(0)
    e = rng.uniform(1, 2, 600)
    x = np.concatenate([e[:, None], rng.normal(size=(600, 31))], 1)             # E is coordinate 0
    many = M.random_direction_pearson(x, e)
    assert M.pearson(x[:, 0], e) == pytest.approx(1.0) and many["median_abs"] < 0.3 < many["max_abs"]
    levels = np.repeat(rng.uniform(1, 2, 3), 200)                               # 3 episodes, one energy each
    x3 = rng.normal(size=(3, 32))[np.repeat(np.arange(3), 200)] + 0.01 * rng.normal(size=(600, 32))
    few = M.random_direction_pearson(x3, levels)
    assert few["median_abs"] > 0.5 > many["median_abs"]
    assert M.within_share([np.full(5, 1.0), np.full(7, 2.0)]) == 0.0
    assert M.within_share([np.array([0.0, 1.0]), np.array([0.0, 1.0])]) == pytest.approx(1.0)
    imgs = rng.integers(0, 256, (4, 2, 2, 3), dtype=np.uint8)
    st = M.stacked_pixels(imgs, 3).reshape(4, 3, 2, 2, 3)
    np.testing.assert_allclose(st[0], np.stack([imgs[0]] * 3) / 255.0, rtol=1e-6)
    np.testing.assert_allclose(st[3], imgs[1:4] / 255.0, rtol=1e-6)


def test_evaluate_zero_policy_acts_zero_and_keeps_each_episode_one_energy():
    """`dreamsac evaluate --policy zero`: the fresh episodes are the autonomous system, a = 0, so
    each probe episode has one energy; random actions change it within the episode."""
    from types import SimpleNamespace

    from dreamsac.envs import make_env
    from dreamsac.evaluation import evaluate as E

    agent = SimpleNamespace(wm=SimpleNamespace(vector_keys=()))                # collect reads only its keys
    share = {}
    for policy in ("zero", "random"):
        env = make_env("probe:pendulum", seed=0, size=16)
        eps = E.collect(env, agent, E.EvalOptions(policy=policy, episodes=3, max_steps=40))
        env.close()
        share[policy] = M.within_share([ep["energy"] for ep in eps])
        if policy == "zero":
            assert all(not ep["action"].any() for ep in eps) and all(len(ep["action"]) == 40 for ep in eps)
    assert share["zero"] < 1e-4 < share["random"]
    with pytest.raises(Exception, match="valid: random, zero, agent"):
        E.evaluate_run(Path("nowhere"), E.EvalOptions(policy="greedy"))


def test_evaluate_vpt_scores_a_perfect_decoder_at_the_cap_and_copy_at_zero(one_thread):
    """evaluate_vpt on synthetic pendulum windows (the bob turns 0.25 rad per step) with the
    model's decoder replaced by the truth: the model gets the cap, the copy and the mean frame 0;
    the same windows with the truth's e_t for a 3 x 3 blur give 0."""
    from dreamsac.envs.probe import Pendulum
    from dreamsac.evaluation import evaluate as E

    torch.manual_seed(0)
    wm = Agent({"image": (64, 64, 3)}, 1, load_config(["tiny"], ["method=dreamerv3"])).eval().wm
    env = Pendulum(0)
    K, H, C = 2, 12, 3
    angles = np.stack([0.3 + k + 0.25 * np.arange(C + H) for k in range(K)])           # (K, C + H)
    frames = np.stack([[env.draw(np.array([a])) for a in row] for row in angles])       # (K, C + H, 64, 64, 3)
    win = {"obs0": {"image": frames[:, C - 1]}, "actions": np.zeros((K, H, 1), np.float32),
           "truth": frames[:, C:], "context": {"obs": {"image": frames[:, :C]},
                                                "prev_actions": np.zeros((K, C, 1), np.float32)}}
    step = iter(range(H))
    wm.decode = lambda state: torch.as_tensor(frames[:, C + next(step)]).float() / 255.0   # the truth
    res = E.evaluate_vpt(wm, win, frames.reshape(-1, 64, 64, 3), use_context=True)
    assert res["cap"] == H and res["sequences"] == K and res["context"] == C and res["threshold"] == 0.025
    assert res["model"]["per_sequence"] == [H, H] and res["model"]["capped_share"] == 1.0
    assert res["references"]["copy"]["median"] == 0 and res["references"]["mean_frame"]["median"] == 0
    assert res["e_median_curve"]["model"] == [0.0] * H
    assert 0.02 < res["truth_mean_sq"] < 0.03
    assert res["truth_mean_sq_range"][0] <= res["truth_mean_sq"] <= res["truth_mean_sq_range"][1]


@pytest.mark.slow
def test_probe_report_shows_vpt_pearson_drift_and_poly_readout(runs, tmp_path):
    from dreamsac.evaluation.probe_report import build_probe_report

    summary = build_probe_report([runs], tmp_path / "report")
    assert any(t.startswith("Long horizons") for t in summary["tables"])
    md = (tmp_path / "report" / "report.md").read_text()
    assert "VPT copy (ref.)" in md and "poly R² momentum" in md and "H drift / spread" in md
    v3 = [json.loads((runs / f"v3_{s}" / "eval" / "metrics.json").read_text()) for s in (0, 1)]
    med = [e["vpt"]["model"]["median"] for e in v3]
    row = next(line for line in md.splitlines() if line.startswith("| probe:pendulum | DreamerV3+Policy |")
               and f"{np.mean(med):.1f} ± {np.std(med):.1f}" in line)
    assert f"{v3[0]['vpt']['references']['copy']['median']:.1f}" in row
    assert f"{np.mean([e['poly_readout']['momentum'] for e in v3]):.3f}" in row


def test_demo_verdict_says_whether_the_open_loop_beats_copy(tmp_path, capsys):
    """`make demo`'s last line: PREDICTS only where the model's position error at H = 16 is below
    copy's and the mean position's, NOT otherwise; a missing metrics.json is one line, exit 2."""
    import importlib.util

    spec = importlib.util.spec_from_file_location("demo_verdict", Path(__file__).parents[1] / "scripts" / "demo_verdict.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    refs = {"copy": {"position_error": {"16": 1.0}}, "mean_position": {"position_error": {"16": 0.9}}}
    base = {"method": "dreamsac", "env": "probe:pendulum", "counters": {"updates": 5}}
    good = {**base, "prediction_context": {"position_error": {"16": 0.3}, "references": refs}}
    bad = {**base, "prediction_context": {"position_error": {"16": 0.95}, "references": refs}}
    assert "PREDICTS" in mod.verdict(good)[-1] and "NOT" in mod.verdict(bad)[-1]
    assert mod.main([str(tmp_path)]) == 2 and "dreamsac evaluate" in capsys.readouterr().err
    # Not predicting, the demo shows the closest committed variant from that run's own files.
    folder = tmp_path / "closest"
    folder.mkdir()
    (folder / "config.yaml").write_text("research:\n  variants: [separable_mlp, sysid]\n")
    scores = {"horizons": {"30": 0.00322}, "position_lost": {"16": 0.25},
              "references": {"copy": {"mse": {"30": 0.012}}, "mean_frame": {"mse": {"30": 0.0064}}}}
    (folder / "metrics.json").write_text(json.dumps({**base, "counters": {"updates": 9000}, "prediction_context": scores}))
    shown = "\n".join(mod.closest(folder))
    assert "3.22e-03" in shown and "1.20e-02" in shown and "25%" in shown and "9000 updates" in shown
    assert "sysid" in shown and "missing" in "\n".join(mod.closest(tmp_path / "nothing"))
    assert (mod.CLOSEST / "metrics.json").exists()  # the committed run the demo points to


def test_probe_targets_read_a_probe_with_options_as_its_probe():
    """The probe report's targets key on the probe, so `probe:spring?params=dm` (the DM setting)
    is judged by the spring's bounds, and a probe the grid lacks is "not measured", not dropped."""
    from dreamsac.evaluation.probe_report import check_targets
    from dreamsac.evaluation.report import Run

    scores = {"position_error": {"16": 0.1}, "foreground_mse": {"16": 0.02}}
    refs = {"copy": {"position_error": {"16": 0.2}, "foreground_mse": {"16": 0.1}},
            "mean_frame": {"position_error": {"16": 2.8}, "foreground_mse": {"16": 0.09}}}
    ev = {"prediction": {**scores, "references": refs}, "probe": {"pearson": -0.95}}
    runs = [Run(Path(f"r{i}"), "DreamSAC", "train", "probe:spring?params=dm", "", i, ev) for i in range(2)]
    by_name = {t["target"]: t for t in check_targets(runs, {})}
    assert by_name["|Pearson(H_phi, E)| >= 0.9 on probe:spring?params=dm (DreamSAC)"]["met"] is True
    assert by_name["DreamSAC beats copy and mean frame at H=16 on probe:spring?params=dm (1 frame context)"]["met"]
    assert by_name["|Pearson(H_phi, E)| >= 0.8 on probe:pendulum (DreamSAC)"]["met"] is None
