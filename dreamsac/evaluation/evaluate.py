"""`dreamsac evaluate RUN`: the paper's world-model evaluations of one run, into RUN/eval/.

    prediction   open-loop image MSE at the paper's horizons (Table 1), foreground
                 MSE, on probes the known-answer position error, and the same scores for the
                 "copy" and "mean frame" references (`evaluate_prediction`)
    energy       sigma_H over a zero-action rollout, Euler vs leapfrog, and each one's MSE (Table 8)
    h_curves     H_phi over time, zero-action and random-action rollouts (Fig. 3b)
    invariance   latents of the same states from several camera azimuths: score and t-SNE (Fig. 3a)
    probe        correlation of the learned H with the true energy along real trajectories
                 (the filtered posterior states of the recorded episodes)
    state_readout  probes: a linear read-out of the true positions and momenta from the latent,
                 its open-loop error per horizon on held-out episodes (`evaluate_readout`)
    vpt          valid prediction time (Botev et al. 2021) on long episodes of their own, with the
                 copy and mean-frame references (`evaluate_vpt`)
    h_drift      the drift of H_phi along a zero-action open loop relative to its spread across
                 the start states (`evaluate_h_drift`)
    poly_readout probes: a polynomial read-out R^2 from the latent to positions and momenta, the
                 regression half of SyMetric (`evaluate_poly_readout`)

Data: fresh episodes of the run's environment (its variant and split), with a uniform-random
policy by default, so that every run of a task is scored on the same trajectories (the seed
is fixed); `zero` acts a = 0 (the CLI's default for a fit on zero-action data) and `agent` uses
the run's own behaviour policy. Whatever does not
apply to a run (no H for DreamerV3, no camera for an env without the `view` variant) is
skipped with a note in metrics.json.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch

from dreamsac.checkpoint import atomic_write_text
from dreamsac.driver import AgentPolicy, Driver, single, uniform, zero
from dreamsac.envs import env_kwargs, make_env, variants_for
from dreamsac.errors import ConfigError
from dreamsac.evaluation import metrics as M
from dreamsac.evaluation import plots
from dreamsac.evaluation.report import safe_name
from dreamsac.replay import windows
from dreamsac.rundir import check_own_paths
from dreamsac.runs import load_run

POLICIES = ("random", "zero", "agent")   # who acts in evaluate's fresh episodes
HORIZONS = {"dmc:humanoid": (5, 10, 16), "dmc": (16, 100), "fetch": (8, 16), "probe": (16, 100)}


def default_horizons(env_name: str) -> tuple[int, ...]:
    """DMC 16 and 100 (Humanoid 5, 10, 16), Fetch 8 and 16."""
    for prefix, hs in HORIZONS.items():
        if env_name.startswith(prefix):
            return hs
    return (16,)


@dataclass
class EvalOptions:
    episodes: int = 4                      # fresh episodes collected for prediction and probes
    max_steps: int = 250                   # agent steps per episode at most
    policy: str = "random"                 # random | zero (a = 0) | agent (the run's behaviour policy)
    horizons: tuple[int, ...] = ()         # () = the paper's for the env
    windows: int = 16                      # prediction windows (start frames)
    drift_steps: int = 100                 # zero-action rollout length for sigma_H
    views: tuple[float, ...] = (0.0, 22.5, 45.0, 67.5, 90.0)
    view_states: int = 8
    tsne: bool = True
    seed: int = 12345
    strip_windows: int = 2
    context: int = 0                       # extra run conditioned on C real frames; 0 = 5 on probes, else none
    overrides: tuple[str, ...] = ()        # "key=value", config.EVAL_KEYS only (e.g. dreamsac.imag_integrator=euler)
    name: str = ""                         # writes RUN/eval_NAME instead of RUN/eval; default from overrides
    vpt_steps: int = 300                   # predicted steps of the VPT windows: the cap of VPT
    vpt_sequences: int = 16                # long episodes collected for VPT, one window each
    vpt_threshold: float = M.VPT_THRESHOLD # e_t above which a predicted frame is no longer valid
    h_drift_steps: int = 200               # zero-action open loop of the relative H drift
    poly_degree: int = 3                   # degree of the polynomial read-out (1..5)
    poly_max_dims: int = 16                # PCA components of the latent before the polynomial
    notes: list[str] = field(default_factory=list)

    def out_dir(self, run: Path) -> Path:
        """RUN/eval, or RUN/eval_NAME for a named or overridden evaluation (which then leaves the
        run's own RUN/eval, the one reports read, as it was)."""
        name = self.name or "_".join(self.overrides)
        return run / (f"eval_{safe_name(name)}" if name else "eval")


def collect(env, agent, opts: EvalOptions, episodes: int | None = None, max_steps: int | None = None,
            seed: int | None = None) -> list[dict]:
    """Episodes as {image (T+1, ...), <vector keys> (T+1, n), action (T, A), energy (T+1,)?,
    state (T+1, d)?}, action[t] leading from frame t to t+1; episode e starts from
    `env.reset(seed=seed + e)` and runs at most `max_steps` agent steps (by default
    `opts.episodes` episodes of at most `opts.max_steps` steps from seed `opts.seed`; the
    random policy draws from a generator seeded with the same seed; `zero` acts a = 0, the
    autonomous system a model fitted on `collect --policy zero` data was trained on)."""
    seed = opts.seed if seed is None else seed
    rng = np.random.default_rng(seed)
    driver = Driver(single(env), info_keys=("energy", "state"))
    keys = ["image", *(k for k in agent.wm.vector_keys if k in env.observation_space.spaces)]
    out_episodes = []
    for e in range(opts.episodes if episodes is None else episodes):
        shape = (1, *env.action_space.shape)
        policy = (AgentPolicy(agent, 1) if opts.policy == "agent" else zero(shape) if opts.policy == "zero"
                  else uniform(rng, shape))
        steps, _ = driver.episode(policy, seed=seed + e, max_steps=opts.max_steps if max_steps is None else max_steps)
        out = {k: np.stack([s[k] for s in steps]) for k in keys}
        out["action"] = np.stack([s["action"] for s in steps[1:]])
        if "energy" in steps[0]:
            out["energy"] = np.asarray([s["energy"] for s in steps], float)
        if "state" in steps[0]:
            out["state"] = np.stack([s["state"] for s in steps])
        out_episodes.append(out)
    return out_episodes


def _torch(d: dict) -> dict:
    return {k: torch.as_tensor(v) for k, v in d.items()}


def _mean_found(curve: np.ndarray) -> float:
    """The mean of a found-bodies curve over the steps where any body was found (NaN if none)."""
    curve = np.asarray(curve, float)
    ok = ~np.isnan(curve)
    return float(curve[ok].mean()) if ok.any() else float("nan")


def evaluate_prediction(wm, win: dict, horizons, out: Path, strips: int, frames: np.ndarray, env=None,
                        use_context: bool = False) -> dict:
    """Open-loop prediction scored three ways, with two references every model must beat.

    mse             per-pixel MSE (the paper's Table 1)
    foreground_mse  MSE on the pixels where truth or prediction leave the background
    position        probes only: the bodies' positions read from the predicted frames against
                    the true ones (world units; a body that cannot be found counts as the
                    image width `2 * half_width`), the share of bodies lost, and the error over
                    the bodies found alone (`position_error_found`: a faint body in the right
                    place is lost but not wrong; NaN where every body is lost)
    references      the same scores for "copy" (the observed frame held still) and
                    "mean_frame" (the mean of the evaluation frames: the best constant under MSE),
                    and on probes "mean_position": every body held at its mean position over
                    the windows' true states, scored by position alone (a blob at the
                    average position, which neither frame reference draws)
    Each score at horizon h is the mean over the first h predicted steps; `curves` per step.
    use_context: condition on the window's C context frames (files get a `context_` prefix).
    """
    obs0, actions = _torch(win["obs0"]), torch.as_tensor(win["actions"])
    truth = torch.as_tensor(win["truth"])
    context = None
    if use_context:
        context = {"obs": _torch(win["context"]["obs"]), "prev_actions": torch.as_tensor(win["context"]["prev_actions"])}
    pred = M.open_loop(wm, obs0, actions, context=context)                 # (K, H, h, w, 3)
    tag = "context_" if use_context else ""
    bg = M.background(frames)
    K, H = actions.shape[:2]
    first = torch.as_tensor(win["obs0"]["image"]).float() / 255.0          # (K, h, w, 3)
    refs = {"copy": first[:, None].expand(K, H, *first.shape[1:]),
            "mean_frame": torch.as_tensor(frames.reshape(-1, *frames.shape[-3:]).mean(0) / 255.0,
                                          dtype=torch.float32).expand(K, H, *first.shape[1:])}
    probe = env is not None and hasattr(env.unwrapped, "locate")
    true_pos = true_positions(env, win["states"]) if probe else None         # (K, H, bodies, 2)

    def positions(found: np.ndarray) -> dict:
        pos = M.position_error(found, true_pos, 2 * env.unwrapped.half_width)
        return {"position_error": pos["error"], "position_lost": pos["lost"], "position_error_found": pos["found_error"]}

    def summary(curves: dict) -> dict:
        at = {name: {str(h): _mean_found(c[:h]) if name == "position_error_found" else float(np.mean(c[:h]))
                     for h in horizons} for name, c in curves.items()}
        return {**at, "curves": {name: c.tolist() for name, c in curves.items()}}

    def score(frames_pred: torch.Tensor) -> dict:
        curves = {"mse": M.prediction_mse(frames_pred, truth)[0], "foreground_mse": M.foreground_mse(frames_pred, truth, bg)}
        if probe:
            curves.update(positions(env.unwrapped.locate(frames_pred.numpy())))
        return summary(curves)

    model = score(pred)
    ref_scores = {k: score(v) for k, v in refs.items()}
    if probe:
        held = np.broadcast_to(true_pos.reshape(-1, *true_pos.shape[-2:]).mean(0), true_pos.shape)
        ref_scores["mean_position"] = summary(positions(held))
    strip_h = min(16, H)
    shown_truth = np.concatenate([win["obs0"]["image"][:strips, None], win["truth"][:strips, :strip_h]], 1)
    shown = torch.cat([first[:strips, None], pred[:strips, :strip_h]], 1).numpy()
    plots.prediction_strip_png(out / f"{tag}prediction.png", shown_truth, shown)
    plots.curve_png(out / f"{tag}mse_curve.png", {"model": np.asarray(model["curves"]["foreground_mse"]),
                                            **{f"{k} (reference)": np.asarray(v["curves"]["foreground_mse"])
                                               for k, v in ref_scores.items() if "foreground_mse" in v["curves"]}},
                    "prediction step", "foreground MSE per pixel")
    return {"horizons": model["mse"], "curve": model["curves"]["mse"], **{k: v for k, v in model.items() if k != "mse"},
            "references": ref_scores, "windows": int(K)}


def flow_r2(pred: torch.Tensor, seen: torch.Tensor, slots: int) -> dict:
    """R^2 of a prior's step against the change the filter sees, pooled over steps: pred and
    seen (S, N*Z), each slot [q, p]. drift_r2 scores the q half, kick_r2 the p half (force and
    action together); 1 is a prior that explains the whole change, 0 one no better than the mean
    change, below 0 worse."""
    pred, seen = (x.reshape(len(x), slots, 2, -1) for x in (pred, seen))    # (S, N, 2, D)
    res = (seen - pred).pow(2).sum((0, 1, 3))                                 # (2,)
    tot = (seen - seen.mean(0)).pow(2).sum((0, 1, 3)).clamp(min=1e-12)
    drift_r2, kick_r2 = (1 - res / tot).tolist()
    return {"drift_r2": drift_r2, "kick_r2": kick_r2}


def _episode_batch(wm, ep: dict) -> dict:
    """One recorded episode as a batch of one (1, T, ...), a_{t-1} at t, is_first at 0."""
    T = len(ep["image"])
    batch = {k: torch.as_tensor(v)[None] for k, v in ep.items() if k not in ("action", "energy", "state")}
    batch["action"] = torch.cat([torch.zeros(1, wm.action_dim), torch.as_tensor(ep["action"])])[None]
    batch["is_first"] = torch.zeros(1, T, dtype=torch.bool)
    batch["is_first"][0, 0] = True
    return batch


def episode_posterior(wm, ep: dict) -> dict:
    """The filter's posterior states (T, ...) along one recorded episode, from its first frame."""
    batch = _episode_batch(wm, ep)
    post, _ = wm.dynamics.observe(wm.embed(batch), batch["action"], batch["is_first"])
    return {k: v[0] for k, v in post.items()}


def episode_states(wm, ep: dict) -> tuple[dict, int]:
    """The states the world model infers along one recorded episode (`WorldModel.episode_states`:
    the filter's posterior, or a sysid model's stacked-frame states), (T', ...), and the first
    frame they cover (T' = T - first)."""
    states, first = wm.episode_states(_episode_batch(wm, ep))
    return {k: v[0] for k, v in states.items()}, first


def true_positions(env, states: np.ndarray) -> np.ndarray:
    """World positions (..., K, 2) of a probe's bodies from true states (..., 2 dim) = (q, p)."""
    base = env.unwrapped
    flat = states.reshape(-1, states.shape[-1])
    pos = np.stack([base.body_positions(s[: base.dim]) for s in flat])              # (M, K, 2)
    return pos.reshape(*states.shape[:-1], *pos.shape[1:])


def readout_target(env, states: np.ndarray) -> np.ndarray:
    """What the state read-out predicts: each body's world position and the momenta p,
    (..., 2K + dim) from true states (..., 2 dim). Positions, not the raw q, so that the
    pendulum's angle does not wrap."""
    pos = true_positions(env, states)
    return np.concatenate([pos.reshape(*pos.shape[:-2], -1), states[..., env.unwrapped.dim:]], -1)


def evaluate_readout(wm, env, episodes: list[dict], horizons, windows_count: int, seed: int) -> dict:
    """Latent state read-out (probes): a ridge regression from the posterior latent to the true
    body positions and momenta, fit on the first half of the episodes; then on windows of the
    held-out half, its prediction from the open-loop latents against the truth per step, as
    RMSE in world units; "copy" holds the first frame's read-out still, "mean" predicts the
    mean target of the fit half. Returns scores at each horizon and the curves."""
    half = max(1, len(episodes) // 2)
    fit_eps, test_eps = episodes[:half], episodes[half:] or episodes[:half]
    xs, ys = [], []
    for ep in fit_eps:
        xs.append(wm.dynamics.latent(wm.dynamics.mode(episode_posterior(wm, ep))).numpy())
        ys.append(readout_target(env, ep["state"]))
    params = M.ridge_fit(np.concatenate(xs), np.concatenate(ys))
    H = max(horizons)
    win = windows(test_eps, H, windows_count, np.random.default_rng(seed + 7))
    start = M.first_frame(wm, _torch(win["obs0"]))
    states = M.rollout(wm, start, torch.as_tensor(win["actions"]))
    pred = np.stack([ridge_predict_latent(wm, params, s) for s in states], 1)              # (K, H, D)
    truth = readout_target(env, win["states"])                                       # (K, H, D)
    copy = np.repeat(ridge_predict_latent(wm, params, start)[:, None], H, 1)
    mean = np.broadcast_to(np.concatenate(ys).mean(0), truth.shape)

    def rmse(p):
        c = np.sqrt(((p - truth) ** 2).mean((0, 2)))
        return {**{str(h): float(c[:h].mean()) for h in horizons}, "curve": c.tolist()}

    return {"model": rmse(pred), "copy": rmse(copy), "mean": rmse(mean),
            "fit_frames": int(sum(len(x) for x in xs)), "windows": int(len(truth)),
            "target": "body positions (world units) and momenta p"}


def evaluate_one_step(wm, episodes: list[dict], env=None) -> dict:
    """Does the prior predict, and what does the filtered state hold? Along the recorded
    episodes (every step after the first):
      kl         the one-step KL(q(s_t | x_<=t) || p(s_t | s_{t-1}, a_{t-1})) of the learned prior,
                 stepped (`img_step`, mode) from the mode of the posterior at t - 1 as an
                 open-loop rollout is, against the "copy" prior that predicts no change
                 (`StateSpaceModel.hold` of that same mode), in nats per step; gain = copy -
                 model. A prior that has learned nothing beyond "the state stays" has a gain
                 of ~0 whatever its loss curve says. Also against the "mean" prior, the best
                 constant one (`StateSpaceModel.average` of all the posteriors scored, with the
                 step's other fields as in `hold`): gain_over_mean = mean - model.
      flow       (a Hamiltonian prior) the two halves of its step at the filtered states, as
                 mean per-slot norms per step: drift = |dt dH/dp| (its change of q) and kick =
                 |dt dH/dq| (the force's change of p), each against the change the filter sees,
                 |q_t - q_{t-1}| and |p_t - p_{t-1}| of the posterior means: drift_share and
                 kick_share. A drift share of ~0 is a prior that holds the bodies still; a
                 kick share of ~0 with a drift share of ~1 is a free particle, which no force
                 turns around, so its open loop drifts off however good its first step is.
                 drift_r2 and kick_r2 (`flow_r2`): how much of those changes the explicit Euler
                 step explains, direction included, as R^2 pooled over steps: q's by dt dH/dp,
                 p's by dt (-dH/dq + g(q) a) with the recorded action. A share of 1 can still
                 point the wrong way; an R^2 near 1 cannot.
      readout_r2 (probes, env given) held-out R^2 of a ridge read-out, fit on the first half of
                 the episodes, from the filtered latent (`latent`: the slot means, or for the
                 RSSM h and the categorical probabilities) and from h alone, to the bodies'
                 positions and, separately, to the momenta. Velocity is not in one frame, so a
                 momentum R^2 near 0 in the latent means the prior's input cannot say where
                 the bodies go next."""
    dyn = wm.dynamics
    kl_model, kl_copy, feats, ys, pairs, flows, changes = [], [], {"latent": [], "deter": []}, [], [], [], []
    for ep in episodes:
        post = episode_posterior(wm, ep)
        mode = dyn.mode(post)
        nxt, cur = {k: v[1:] for k, v in post.items()}, {k: v[:-1] for k, v in mode.items()}
        action = torch.as_tensor(ep["action"][: len(ep["image"]) - 1])    # (T-1, A): a_t, frame t -> t+1
        step_prior = dyn.img_step(cur, action, mode=True)
        kl_model.append(dyn.kl(nxt, step_prior).float().numpy())
        kl_copy.append(dyn.kl(nxt, dyn.hold(cur, step_prior)).float().numpy())
        pairs.append((nxt, step_prior))
        if dyn.hamiltonian is not None:
            drift, kick = dyn.split(dyn.autonomous_change(cur["mean"]))                  # (T-1, N, D) each
            seen = nxt["mean"].float() - cur["mean"].float()                             # (T-1, N, Z)
            dq, dp = dyn.split(seen)
            flows.append(torch.stack([drift, kick, dq, dp]).norm(dim=-1).mean(-1))  # (4, T-1)
            # the explicit Euler step's change, action included: [dt dH/dp, dt (-dH/dq + g(q) a)]
            euler = dyn.step_change(cur["mean"], action)                                 # recorded a in [-1, 1]
            changes.append((euler.flatten(1), seen.flatten(1)))                          # (T-1, N*Z) each
        if env is not None:
            feats["latent"].append(dyn.latent(mode).numpy()[1:])
            feats["deter"].append(post["deter"].float().numpy()[1:])
            ys.append(readout_target(env, ep["state"])[1:])
    model, copy = float(np.concatenate(kl_model).mean()), float(np.concatenate(kl_copy).mean())
    avg = dyn.average({k: torch.cat([nxt[k] for nxt, _ in pairs]) for k in pairs[0][0]})
    mean = float(np.concatenate([dyn.kl(nxt, dyn.hold(avg, prior)).float().numpy() for nxt, prior in pairs]).mean())
    out = {"kl": {"model": model, "copy": copy, "gain": copy - model, "mean": mean, "gain_over_mean": mean - model},
           "steps": int(sum(len(k) for k in kl_model))}
    if flows:
        drift, kick, seen_dq, seen_dp = torch.cat(flows, 1).mean(1).tolist()
        out["flow"] = {"drift": drift, "kick": kick, "observed_dq": seen_dq, "observed_dp": seen_dp,
                       "drift_share": drift / max(seen_dq, 1e-12), "kick_share": kick / max(seen_dp, 1e-12),
                       **flow_r2(*(torch.cat(x) for x in zip(*changes)), dyn.slots)}
    if env is not None and len(episodes) > 1:
        half = len(episodes) // 2
        y_fit, y_test = np.concatenate(ys[:half]), np.concatenate(ys[half:])
        npos = y_fit.shape[-1] - env.unwrapped.dim                     # positions first, then momenta
        groups = {"position": slice(0, npos), "momentum": slice(npos, None)}
        out["readout_r2"] = {}
        for name, xs in feats.items():
            pred = M.ridge_predict(M.ridge_fit(np.concatenate(xs[:half]), y_fit), np.concatenate(xs[half:]))
            out["readout_r2"][name] = {g: M.r_squared(pred[:, sl], y_test[:, sl]) for g, sl in groups.items()}
    return out


def ridge_predict_latent(wm, params, state: dict) -> np.ndarray:
    """The ridge read-out of a state's latent summary (`StateSpaceModel.latent`): (B, D)."""
    return M.ridge_predict(params, wm.dynamics.latent(state).numpy())


def evaluate_energy(wm, win: dict, opts: EvalOptions, out: Path) -> dict:
    dyn = wm.dynamics
    obs0 = _torch(win["obs0"])
    K, A = win["actions"].shape[0], win["actions"].shape[-1]
    start = M.first_frame(wm, obs0)
    zero = torch.zeros(K, opts.drift_steps, A)
    table, curves = {}, {}
    h_mse = min(16, win["actions"].shape[1])
    for integrator in ("euler", "leapfrog"):
        energies = M.energy_rollout(wm, start, zero, integrator)          # (T+1, K)
        pred = M.open_loop(wm, obs0, torch.as_tensor(win["actions"][:, :h_mse]), integrator)
        _, mse = M.prediction_mse(pred, torch.as_tensor(win["truth"][:, :h_mse]))
        table[integrator] = {"sigma_h": M.energy_drift(energies), f"mse_h{h_mse}": mse}
        curves[f"zero action, {integrator}"] = energies.mean(1).numpy()
    rng = torch.Generator().manual_seed(opts.seed)
    rand = torch.rand(K, opts.drift_steps, A, generator=rng) * 2 - 1
    curves["random action, " + dyn.imag_integrator] = M.energy_rollout(wm, start, rand, dyn.imag_integrator).mean(1).numpy()
    plots.curve_png(out / "energy.png", curves, "imagined step", "H_phi (mean over starts)")
    return {"table8": table, "steps": opts.drift_steps,
            "h_curves": {k: v.tolist() for k, v in curves.items()}}


def evaluate_invariance(wm, env, opts: EvalOptions, out: Path, keys: list[str]) -> dict:
    base = env.unwrapped
    rng = np.random.default_rng(opts.seed + 1)
    images, vectors = [], []
    for m in range(opts.view_states):
        obs, _ = env.reset(seed=opts.seed + 1000 + m)
        for _ in range(10):
            obs, *_ = env.step(rng.uniform(-1, 1, env.action_space.shape).astype(np.float32))
        images.append([base.render_from(az) for az in opts.views])
        vectors.append({k: obs[k] for k in keys if k != "image"})
    images = np.asarray(images)                                             # (M, V, h, w, 3)
    Mn, V = images.shape[:2]
    obs = {"image": torch.as_tensor(images.reshape(Mn * V, *images.shape[2:]))}
    for k in vectors[0]:
        obs[k] = torch.as_tensor(np.repeat(np.stack([v[k] for v in vectors]), V, 0))
    z = wm.dynamics.latent(M.first_frame(wm, obs)).reshape(Mn, V, -1)
    result = M.invariance(z)
    result.update({"views": list(opts.views), "states": Mn})
    plots.views_png(out / "views.png", images[:4])
    if opts.tsne:
        try:
            from sklearn.manifold import TSNE
        except ImportError:
            opts.notes.append("t-SNE skipped: scikit-learn is not installed (pip install 'dreamsac[eval]')")
        else:
            emb = TSNE(2, perplexity=min(30.0, (Mn * V - 1) / 3), init="pca",
                       random_state=opts.seed).fit_transform(z.reshape(Mn * V, -1).numpy())
            plots.tsne_png(out / "tsne.png", emb.reshape(Mn, V, 2), opts.views)
    return result


def evaluate_probe(wm, episodes: list[dict], out: Path) -> dict:
    """Learned H_phi along each real episode vs the true energy: H_phi of the inferred states'
    mode (`episode_states`: the filter's posterior, DreamSAC's slot means; a stacked-frame
    sysid model's own states from frame C - 1 on) at every frame of the recorded (true)
    trajectories, against `info["energy"]` of those frames. Pooled over the episodes and per
    episode; `energy_within_share` says how much of E varies within an episode (0 with zero
    actions: each episode is one energy, the per-episode correlation ranks noise and the pooled
    one ranks `episodes` energy levels); the reference `random_direction` is |Pearson| of random
    linear functions of the same latent (`metrics.random_direction_pearson`), the trivial answer
    a learned H must beat."""
    dyn = wm.dynamics
    learned, true, latents = [], [], []
    for ep in episodes:
        states, first = episode_states(wm, ep)
        mode = dyn.mode(states)
        learned.append(dyn.energy(mode["stoch"]).numpy())
        latents.append(dyn.latent(mode).numpy())
        true.append(ep["energy"][first:])
    per_episode = [M.pearson(a, b) for a, b in zip(learned, true)]
    plots.scatter_png(out / "probe_energy.png", np.concatenate(true), np.concatenate(learned),
                      "true energy", "learned H_phi")
    with np.errstate(invalid="ignore", divide="ignore"):
        per_episode_mean = float(np.nanmean(per_episode)) if np.isfinite(per_episode).any() else float("nan")
    return {"pearson": M.pearson(np.concatenate(learned), np.concatenate(true)),
            "pearson_per_episode_mean": per_episode_mean, "frames": int(sum(map(len, true))),
            "episodes": len(true), "energy_within_share": M.within_share(true),
            "references": {"random_direction": M.random_direction_pearson(np.concatenate(latents), np.concatenate(true))},
            "states": ("filtered: the posterior mode at every frame of the recorded episodes" if first == 0 else
                       f"stacked: the mode of the state inferred from the {first + 1} frames up to each frame "
                       f"(WorldModel.episode_states), at every frame from frame {first} on")}


def _start_state(wm, win: dict, use_context: bool) -> dict:
    """The state a window's open loop starts from: after its C context frames, or its one frame."""
    if use_context:
        return M.observe_context(wm, _torch(win["context"]["obs"]), torch.as_tensor(win["context"]["prev_actions"]))
    return M.first_frame(wm, _torch(win["obs0"]))


def evaluate_vpt(wm, win: dict, frames: np.ndarray, threshold: float = M.VPT_THRESHOLD, out: Path | None = None,
                 use_context: bool = False) -> dict:
    """Valid prediction time (Botev et al. 2021, `jaxline_train.py`): on each window, the open
    loop from its start (after its C context frames with use_context, else its one frame) with
    the recorded actions; per predicted frame e_t = mean((truth - pred)^2) / mean(truth^2)
    (`normalised_frame_error`, images in [0, 1]); VPT = the number of predicted steps before the
    first e_t > threshold, the window's length H (the cap) where none exceeds it
    (`valid_prediction_time`). The same for "copy" (the last observed frame held still) and
    "mean_frame" (the mean of `frames`, here the long episodes' frames). Reports each one's
    median and interquartile range over the windows (`vpt_summary`), the median e_t per step,
    and mean(truth^2), the denominator, which depends on the background.
    win: `replay.windows` (K windows of H steps); frames (N, h, w, 3) uint8."""
    actions = torch.as_tensor(win["actions"])
    K, H = actions.shape[:2]
    truth = win["truth"]                                                    # (K, H, h, w, 3) uint8
    first = torch.as_tensor(win["obs0"]["image"]).float() / 255.0          # (K, h, w, 3)
    mean_frame = torch.as_tensor(frames.reshape(-1, *frames.shape[-3:]).mean(0) / 255.0, dtype=torch.float32)
    errs = {name: np.empty((K, H)) for name in ("model", "copy", "mean_frame")}
    truth_sq = np.empty((K, H))
    states = M.rollout(wm, _start_state(wm, win, use_context), actions)
    for t, state in enumerate(states):                                      # one step at a time: H can be long
        y = torch.as_tensor(truth[:, t]).float() / 255.0
        errs["model"][:, t] = M.normalised_frame_error(wm.decode(state).float().clamp(0, 1), y)
        errs["copy"][:, t] = M.normalised_frame_error(first, y)
        errs["mean_frame"][:, t] = M.normalised_frame_error(mean_frame.expand_as(y), y)
        truth_sq[:, t] = (y.double() ** 2).mean((-3, -2, -1)).numpy()
    scores = {k: M.vpt_summary(M.valid_prediction_time(e, threshold), H) for k, e in errs.items()}
    curves = {k: np.median(e, 0) for k, e in errs.items()}
    if out is not None:
        plots.curve_png(out / "vpt_error.png", {"model": curves["model"], "copy (reference)": curves["copy"],
                                                "mean frame (reference)": curves["mean_frame"],
                                                f"threshold {threshold:g}": np.full(H, threshold)},
                        "predicted step (0: the first)", "e_t = MSE / mean(truth^2), median")
    return {"model": scores["model"], "references": {"copy": scores["copy"], "mean_frame": scores["mean_frame"]},
            "threshold": float(threshold), "cap": int(H), "sequences": int(K),
            "context": int(win["context"]["obs"]["image"].shape[1]) if use_context else 1,
            "truth_mean_sq": float(truth_sq.mean()), "truth_mean_sq_range": [float(truth_sq.min()), float(truth_sq.max())],
            "e_median_curve": {k: v.tolist() for k, v in curves.items()}}


def evaluate_vpt_run(wm, agent, cfg, opts: EvalOptions, context: int, out: Path) -> dict | None:
    """VPT on episodes of its own, long enough not to cap it: `opts.vpt_sequences` episodes of
    `opts.vpt_steps + context - 1` agent steps (the env's time limit raised to that; the seeds
    follow the other episodes' so they are new states), one window each after its C context
    frames. The cap is the predicted steps of the windows; where episodes end early it is
    lowered to the longest that some episode allows (`cap` < `requested_steps`, with a note),
    and only those long enough are scored. None (with a note) where none is."""
    steps = opts.vpt_steps + context - 1
    env = make_env(cfg.env.name, seed=opts.seed, **{**env_kwargs(cfg), "time_limit": steps})
    try:
        episodes = collect(env, agent, opts, episodes=opts.vpt_sequences, max_steps=steps, seed=opts.seed + 10_000)
    finally:
        env.close()
    longest = max(len(ep["action"]) for ep in episodes)
    cap = min(opts.vpt_steps, longest - context + 1)
    if cap < 1:
        opts.notes.append(f"vpt skipped: no episode is longer than the {context} context frames")
        return None
    if cap < opts.vpt_steps:
        opts.notes.append(f"vpt: episodes ended after {longest} steps, so VPT is capped at {cap} predicted steps, "
                          f"not the {opts.vpt_steps} asked for")
    win = windows(episodes, cap, opts.vpt_sequences, np.random.default_rng(opts.seed + 11), context)
    frames = np.concatenate([ep["image"] for ep in episodes])
    res = evaluate_vpt(wm, win, frames, opts.vpt_threshold, out, use_context=context > 1)
    if res["model"]["capped_share"] > 0:
        opts.notes.append(f"vpt: {res['model']['capped_share']:.0%} of the model's windows reached the cap of "
                          f"{cap} steps (their VPT is at least that)")
    return {**res, "requested_steps": int(opts.vpt_steps), "episode_steps": int(steps),
            "episodes": len(episodes), "policy": opts.policy}


def evaluate_h_drift(wm, win: dict, steps: int, use_context: bool = False) -> dict:
    """The drift of H_phi along a `steps`-step zero-action open loop (`rollout`, the model's
    imagination integrator) from each window's start state (after its C context frames with
    use_context), relative to H_phi's spread across those start states
    (`relative_energy_drift`: ratio = mean std over time / std over starts)."""
    start = _start_state(wm, win, use_context)
    K, A = win["actions"].shape[0], win["actions"].shape[-1]
    energies = M.energy_rollout(wm, start, torch.zeros(K, steps, A))          # (steps + 1, K)
    return {**M.relative_energy_drift(energies), "steps": int(steps), "starts": int(K),
            "integrator": getattr(wm.dynamics, "imag_integrator", None),
            "context": int(win["context"]["obs"]["image"].shape[1]) if use_context else 1}


def evaluate_poly_readout(wm, env, episodes: list[dict], degree: int = 3, max_dims: int = 16,
                          context: int = 5) -> dict:
    """A polynomial read-out (`metrics.poly_readout`: standardised latent, PCA to <= max_dims,
    monomials up to `degree`, ridge with a cross-validated alpha) from the latent summary of the
    inferred states (`StateSpaceModel.latent` of the mode of `episode_states`)
    to the bodies' positions and momenta (`readout_target`), fit on the frames of the first half
    of the episodes and scored as held-out R^2 on the second half, positions and momenta apart;
    `degree_1` is the same pipeline with degree 1 (what the polynomial adds). `references`: the
    same read-out from trivial latents on the same frames, `pixels` (the `context` frames up to
    each frame, stacked: the input with nothing learned, `metrics.stacked_pixels`) and `noise`
    (Gaussian, the latent's size: the floor)."""
    dyn = wm.dynamics
    xs, ys, pix = [], [], []
    for ep in episodes:
        states, first = episode_states(wm, ep)
        xs.append(dyn.latent(dyn.mode(states)).numpy().astype(np.float64))
        ys.append(readout_target(env, ep["state"][first:]))
        pix.append(M.stacked_pixels(ep["image"], context)[first:])
    half = max(1, len(episodes) // 2)
    test = slice(half, None) if len(episodes) > 1 else slice(0, 1)
    x_fit, y_fit = np.concatenate(xs[:half]), np.concatenate(ys[:half])
    x_test, y_test = np.concatenate(xs[test]), np.concatenate(ys[test])
    groups = np.concatenate([np.full(len(x), i) for i, x in enumerate(xs[:half])])
    npos = y_fit.shape[-1] - env.unwrapped.dim                               # positions first, then momenta
    sl = {"position": slice(0, npos), "momentum": slice(npos, None)}
    def score(x_fit, x_test, d):
        pred, info = M.poly_readout(x_fit, y_fit, x_test, d, max_dims, groups=groups)
        return {**{g: M.r_squared(pred[:, s], y_test[:, s]) for g, s in sl.items()}, **info}

    out = {"poly": score(x_fit, x_test, degree), "degree_1": score(x_fit, x_test, 1)}
    if len(episodes) < 2:
        out["poly"]["note"] = "one episode: fit and scored on the same frames"
    noise = np.random.default_rng(0).standard_normal((len(x_fit) + len(x_test), x_fit.shape[1]))
    refs = {"pixels": {**score(np.concatenate(pix[:half]), np.concatenate(pix[test]), degree), "frames": int(context)},
            "noise": score(noise[: len(x_fit)], noise[len(x_fit):], degree)}
    return {**out["poly"], "degree_1": out["degree_1"],
            "references": {k: {m: v[m] for m in ("position", "momentum", "pca_dims", "frames") if m in v}
                           for k, v in refs.items()},
            "target": "body positions (world units) and momenta p",
            "latent": "StateSpaceModel.latent(mode(WorldModel.episode_states))"}


@torch.no_grad()
def evaluate_run(run: str | Path, opts: EvalOptions | None = None) -> dict:
    """Evaluate RUN (a run directory) and write RUN/eval/metrics.json and the PNGs."""
    opts = opts or EvalOptions()
    if opts.policy not in POLICIES:
        raise ConfigError(f"unknown policy {opts.policy!r}; valid: {', '.join(POLICIES)}")
    if not 1 <= opts.poly_degree <= 5:
        raise ConfigError(f"poly_degree must be 1 to 5 (SyMetric's orders), got {opts.poly_degree}")
    if opts.vpt_steps < 1 or opts.vpt_sequences < 1 or opts.h_drift_steps < 1 or not opts.vpt_threshold > 0:
        raise ConfigError("vpt_steps, vpt_sequences and h_drift_steps must be >= 1 and vpt_threshold > 0")
    run = Path(run)
    out = opts.out_dir(run)
    check_own_paths(run, (out.name,))  # RUN/eval -> elsewhere is refused, never written through
    cfg, agent, counters = load_run(run, overrides=opts.overrides)
    wm = agent.wm
    out.mkdir(exist_ok=True)
    horizons = tuple(opts.horizons) or default_horizons(cfg.env.name)
    torch.manual_seed(opts.seed)
    env = make_env(cfg.env.name, seed=opts.seed, **env_kwargs(cfg))
    result = {"run": str(run), "env": cfg.env.name, "variant": cfg.env.variant, "split": cfg.env.split,
              "method": cfg.method, "explore": cfg.explore.kind, "counters": counters}
    try:
        episodes = collect(env, agent, opts)
        rng = np.random.default_rng(opts.seed)
        context = opts.context or (5 if cfg.env.name.startswith("probe:") else 1)
        win = windows(episodes, max(horizons), opts.windows, rng, context)
        frames = np.concatenate([ep["image"] for ep in episodes])
        result["prediction"] = evaluate_prediction(wm, win, horizons, out, opts.strip_windows, frames, env)
        if context > 1:  # the same windows, the model first observing C real frames
            result["prediction_context"] = {"context": context, **evaluate_prediction(
                wm, win, horizons, out, opts.strip_windows, frames, env, use_context=True)}
        has_h = wm.dynamics.hamiltonian is not None
        if has_h:
            result["energy"] = evaluate_energy(wm, win, opts, out)
        else:
            opts.notes.append(f"energy drift and H curves skipped: {cfg.method} has no Hamiltonian")
        if "view" in variants_for(cfg.env.name):
            keys = ["image", *wm.vector_keys]
            result["invariance"] = evaluate_invariance(wm, env, opts, out, keys)
        else:
            opts.notes.append(f"view invariance skipped: {cfg.env.name} has no view variant")
        if cfg.env.name.startswith("probe:"):
            result["state_readout"] = evaluate_readout(wm, env, episodes, horizons, opts.windows, opts.seed)
            if has_h:
                result["probe"] = evaluate_probe(wm, episodes, out)
            else:
                opts.notes.append("probe energy correlation skipped: no learned H")
        # last, so that the other metrics draw the same random numbers as without it
        result["one_step"] = evaluate_one_step(wm, episodes, env if cfg.env.name.startswith("probe:") else None)
        # after it, for the same reason: long-horizon and latent-structure metrics (issue 41)
        if cfg.env.name.startswith("probe:"):
            result["poly_readout"] = evaluate_poly_readout(wm, env, episodes, opts.poly_degree, opts.poly_max_dims,
                                                           context=context)
        if has_h:
            result["h_drift"] = evaluate_h_drift(wm, win, opts.h_drift_steps, use_context=context > 1)
        else:
            opts.notes.append(f"h_drift skipped: {cfg.method} has no Hamiltonian")
        vpt = evaluate_vpt_run(wm, agent, cfg, opts, context, out)
        if vpt is not None:
            result["vpt"] = vpt
    finally:
        env.close()
    result["options"] = {k: v for k, v in asdict(opts).items() if k != "notes"}
    result["notes"] = opts.notes
    atomic_write_text(out / "metrics.json", json.dumps(result, indent=2) + "\n")
    return result
