"""The paper's evaluation quantities as functions of tensors (paper §4, Supp. E, F).

    open_loop        condition on one real frame (or C context frames), roll the prior out with
                     the recorded actions, decode: predicted frames (B, H, h, w, 3) in [0, 1]
    prediction_mse   mean squared error per pixel on [0, 1] intensities, per step (H,) and mean
    energy_drift     sigma_H = std over time of H_phi(z_t), averaged over rollouts (Supp. F)
    invariance       mean latent distance across views of one state / across states in one view
    pearson          linear correlation (learned H vs true energy on the probes)
    normalised_frame_error, valid_prediction_time, vpt_summary
                     e_t = mean((truth - pred)^2) / mean(truth^2) per frame and the valid
                     prediction time (VPT) of Botev et al. 2021, median and IQR over sequences
    relative_energy_drift  sigma_H of open loops over the spread of H across their start states
    polynomial_features, poly_readout
                     the polynomial read-out of SyMetric (Higgins et al. 2021): PCA, monomials,
                     ridge with a cross-validated alpha
"""

from __future__ import annotations

import itertools
import math

import numpy as np
import torch


def first_frame(wm, obs: dict[str, torch.Tensor]) -> dict:
    """Posterior state after observing one frame from the initial state; obs (B, ...)."""
    B = obs["image"].shape[0]
    embed = wm.embed({k: v[:, None] for k, v in obs.items()})[:, 0]
    zeros = torch.zeros(B, wm.action_dim, device=embed.device)       # no action before a first frame
    first = torch.ones(B, dtype=torch.bool, device=embed.device)
    post, _ = wm.dynamics.obs_step(wm.dynamics.initial(B), zeros, embed, first)
    return wm.dynamics.mode(post)


def observe_context(wm, obs: dict[str, torch.Tensor], prev_actions: torch.Tensor) -> dict:
    """Posterior state at the last of C real frames: obs {key: (B, C, ...)}, prev_actions
    (B, C, A) = a_{t-1} of each frame (the first is ignored: it starts from the initial state)."""
    B, C = obs["image"].shape[:2]
    is_first = torch.zeros(B, C, dtype=torch.bool)
    is_first[:, 0] = True
    # the world model's own start (`WorldModel.observe_context`): the filter's last posterior,
    # or, with an objective that infers its start otherwise, that
    return wm.observe_context({**obs, "action": prev_actions, "is_first": is_first})


def rollout(wm, state: dict, actions: torch.Tensor, integrator: str | None = None) -> list[dict]:
    """Prior states s_1..s_H from `state` with actions (B, H, A); mode (mean) transitions."""
    return wm.dynamics.rollout(state, actions, **({"integrator": integrator} if integrator else {}))


@torch.no_grad()
def open_loop(wm, obs0: dict[str, torch.Tensor], actions: torch.Tensor,
              integrator: str | None = None, context: dict | None = None) -> torch.Tensor:
    """obs0 (B, ...) one real frame; actions (B, H, A) = a_0..a_{H-1}, where a_t leads from
    frame t to t+1 -> predicted frames 1..H (B, H, h, w, 3) in [0, 1]. With `context`
    ({"obs": {key: (B, C, ...)}, "prev_actions": (B, C, A)}, ending at frame 0) the model
    observes C real frames first, as DreamerV3's open-loop videos do."""
    state = first_frame(wm, obs0) if context is None else observe_context(wm, context["obs"], context["prev_actions"])
    frames = [wm.decode(s).float() for s in rollout(wm, state, actions, integrator)]
    return torch.stack(frames, 1).clamp(0, 1)


def prediction_mse(pred: torch.Tensor, truth: torch.Tensor) -> tuple[np.ndarray, float]:
    """pred (B, H, h, w, 3) in [0, 1], truth uint8 of the same shape -> per-step MSE (H,), mean."""
    err = ((pred.float() - truth.float() / 255.0) ** 2).mean((0, 2, 3, 4))     # (H,)
    curve = err.cpu().numpy().astype(float)
    return curve, float(curve.mean())


def background(frames: np.ndarray) -> np.ndarray:
    """The static background of a set of frames (N, h, w, 3) uint8: the per-pixel median, in
    [0, 1] (moving objects cover any one pixel in few frames, so they drop out)."""
    return np.median(np.asarray(frames).reshape(-1, *frames.shape[-3:]), 0).astype(np.float32) / 255.0


def foreground_mse(pred: torch.Tensor, truth: torch.Tensor, bg: np.ndarray, tol: float = 0.1) -> np.ndarray:
    """Per-step MSE over the foreground only: the pixels where the truth *or* the prediction
    differs from the background by more than `tol` (max over RGB). pred (B, H, h, w, 3) in
    [0, 1], truth uint8 alike, bg (h, w, 3) in [0, 1] -> (H,).

    The squared error summed over that union is divided by the number of *true* foreground
    pixels (the objects' size), not by the union's: a blur that draws the background is
    scored on the object it misses (close to a miss: the mean frame scores 0.9 of one), a faint
    haze cannot lower the score by enlarging the mask, and a sharp object in a slightly wrong
    place is counted on both its true and its predicted pixels (up to 2x a miss), so this
    metric alone is not enough either: see `position_error`.
    """
    p, t = pred.float(), truth.float() / 255.0
    b = torch.as_tensor(bg, dtype=p.dtype)
    true_fg = (t - b).abs().amax(-1) > tol                                          # (B, H, h, w)
    mask = true_fg | ((p - b).abs().amax(-1) > tol)
    err = ((p - t) ** 2).mean(-1)                                                   # (B, H, h, w)
    num = (err * mask).sum((0, 2, 3))
    den = true_fg.sum((0, 2, 3)).clamp(min=1)
    return (num / den).cpu().numpy().astype(float)


def position_error(found: np.ndarray, true: np.ndarray, lost_penalty: float) -> dict:
    """Known-answer position error of predicted frames. found (B, H, K, 2) positions read from
    the predictions (NaN: lost), true (B, H, K, 2) -> per-step curves (H,): `error` (world
    units, a lost body counts as `lost_penalty`), `lost` (fraction of bodies not found) and
    `found_error` (the mean distance over the bodies found, NaN at a step where none is).
    `found_error` with `lost` separates a body drawn too faintly to be found but in the right
    place (small found_error, lost > 0) from one drawn sharp in the wrong place; it alone ranks
    nothing, since a prediction that loses every hard body scores only its easy ones."""
    dist = np.linalg.norm(found - true, axis=-1)                                     # (B, H, K)
    lost = np.isnan(dist)
    n_found = (~lost).sum((0, 2))                                                    # (H,)
    found_error = np.where(lost, 0.0, dist).sum((0, 2)) / np.maximum(n_found, 1)
    return {"error": np.where(lost, lost_penalty, dist).mean((0, 2)), "lost": lost.mean((0, 2)),
            "found_error": np.where(n_found > 0, found_error, np.nan)}


def ridge_fit(x: np.ndarray, y: np.ndarray, alpha: float = 1e-2) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Linear read-out y ~ x W + b by ridge regression on standardised x: x (N, D), y (N, K)
    -> (W, b, (mean, std) of x) for `ridge_predict`."""
    mu, sd = x.mean(0), x.std(0) + 1e-6
    z = (x - mu) / sd
    ym = y.mean(0)
    w = np.linalg.solve(z.T @ z + alpha * len(z) * np.eye(z.shape[1]), z.T @ (y - ym))
    return w, ym, np.stack([mu, sd])


def ridge_predict(params, x: np.ndarray) -> np.ndarray:
    w, b, (mu, sd) = params
    return ((x - mu) / sd) @ w + b


def r_squared(pred: np.ndarray, truth: np.ndarray) -> float:
    """1 - SSE / SST over every row and column of (M, D) arrays (SST about each column's mean)."""
    return float(1 - ((pred - truth) ** 2).sum() / ((truth - truth.mean(0)) ** 2).sum())


def energy_drift(energies: torch.Tensor) -> float:
    """energies (T, B) = H_phi along B rollouts -> sigma_H: std over time, mean over rollouts."""
    return float(energies.float().std(0, unbiased=True).mean())


@torch.no_grad()
def energy_rollout(wm, state: dict, actions: torch.Tensor, integrator: str | None = None) -> torch.Tensor:
    """H_phi(z_t) for t = 0..H along `rollout` with actions (B, H, A) -> (H+1, B); integrator
    None: the model's own imagination step."""
    states = [state, *rollout(wm, state, actions, integrator)]
    return torch.stack([wm.dynamics.energy(s["stoch"]) for s in states])


def invariance(z: torch.Tensor) -> dict:
    """z (M states, V views, D) -> distances and their ratio (0: the view does not matter)."""
    M, V = z.shape[:2]
    same = torch.stack([torch.pdist(z[m]).mean() for m in range(M)]).mean()      # across views
    diff = torch.stack([torch.pdist(z[:, v]).mean() for v in range(V)]).mean()   # across states
    return {"same_state_across_views": float(same), "across_states_same_view": float(diff),
            "ratio": float(same / diff.clamp(min=1e-12))}


def pearson(x: np.ndarray, y: np.ndarray) -> float:
    x, y = np.asarray(x, float).ravel(), np.asarray(y, float).ravel()
    x, y = x - x.mean(), y - y.mean()
    denom = np.sqrt((x * x).sum() * (y * y).sum())
    return float((x * y).sum() / denom) if denom > 0 else float("nan")


def random_direction_pearson(x: np.ndarray, y: np.ndarray, directions: int = 256, seed: int = 0) -> dict:
    """The trivial answer to "does H track E": |Pearson(x u, y)| for random directions u ~ N(0, I)
    of the standardised latent x (N, D), against y (N,). A learned H whose |Pearson| is within
    this spread ranks the energies no better than an arbitrary linear function of the same
    latent does (with few episodes of one energy each, that can be high). Returns the median,
    the 90th percentile and the largest |r| over the directions."""
    x = np.asarray(x, float).reshape(len(x), -1)
    z = (x - x.mean(0)) / (x.std(0) + 1e-12)
    u = np.random.default_rng(seed).standard_normal((z.shape[1], directions))
    r = np.abs([pearson(z @ u[:, j], y) for j in range(directions)])
    r = r[np.isfinite(r)]
    if not len(r):
        return {"median_abs": float("nan"), "q90_abs": float("nan"), "max_abs": float("nan"), "directions": 0}
    return {"median_abs": float(np.median(r)), "q90_abs": float(np.percentile(r, 90)), "max_abs": float(r.max()),
            "directions": int(len(r))}


def within_share(groups: list[np.ndarray]) -> float:
    """The share of the variance of the pooled values that lies within the groups (mean
    within-group variance over the pooled variance): 0 where each group is one constant (one
    energy per zero-action episode), so a per-group correlation has nothing to rank."""
    pooled = np.concatenate([np.asarray(g, float) for g in groups])
    total = pooled.var()
    within = np.average([np.asarray(g, float).var() for g in groups], weights=[len(g) for g in groups])
    return float(within / total) if total > 0 else float("nan")


def stacked_pixels(images: np.ndarray, frames: int) -> np.ndarray:
    """images (T, h, w, C) uint8 -> (T, frames * h * w * C) float32 in [0, 1]: at each t the
    `frames` frames up to t, the first repeated before the start. The trivial latent of a
    read-out: what a stacked-frame encoder sees, with nothing learned."""
    x = np.asarray(images, np.float32).reshape(len(images), -1) / 255.0
    idx = np.clip(np.arange(len(x))[:, None] + np.arange(1 - frames, 1)[None], 0, None)     # (T, frames)
    return x[idx].reshape(len(x), -1)


# ----------------------------------------------------------------------------- long horizons
VPT_THRESHOLD = 0.025   # Botev et al. 2021, `evaluation_vpt.vpt_threshold`


def normalised_frame_error(pred, truth) -> np.ndarray:
    """e_t of Botev et al. (2021; `physics_inspired_models/jaxline_train.py`,
    `_eval_batch_vpt`): for each frame, mean((truth - pred)^2) / mean(truth^2), both means over
    that frame's pixels and channels. pred, truth (..., h, w, C) in [0, 1] (tensors or arrays)
    -> (...). An all-zero truth frame gives inf (or NaN where pred is also zero)."""
    p, t = (np.asarray(x.detach().cpu() if torch.is_tensor(x) else x, np.float64) for x in (pred, truth))
    num = ((t - p) ** 2).mean((-3, -2, -1))
    den = (t ** 2).mean((-3, -2, -1))
    with np.errstate(divide="ignore", invalid="ignore"):
        return num / den


def valid_prediction_time(errors, threshold: float = VPT_THRESHOLD) -> np.ndarray:
    """VPT per sequence as Botev et al. count it: errors (..., T) = e_t of the T predicted
    frames -> (...) ints, the index of the first frame with e_t > threshold, i.e. the number of
    valid predicted steps before it; T (the cap) where no frame exceeds it. NaN never exceeds."""
    over = np.asarray(errors, float) > threshold
    return np.where(over.any(-1), over.argmax(-1), over.shape[-1])


def vpt_summary(vpt, cap: int) -> dict:
    """Median and interquartile range of per-sequence VPTs (the median is Botev et al.'s
    headline), their mean, the share of sequences that reached the cap, and the list."""
    v = np.asarray(vpt, float)
    q25, med, q75 = np.percentile(v, [25, 50, 75])
    return {"median": float(med), "q25": float(q25), "q75": float(q75), "iqr": float(q75 - q25),
            "mean": float(v.mean()), "median_over_cap": float(med / cap), "capped_share": float((v >= cap).mean()),
            "per_sequence": [int(x) for x in v]}


def relative_energy_drift(energies: torch.Tensor) -> dict:
    """energies (T+1, B) = H along B open loops from B start states -> the drift of H relative to
    its spread across states: `drift` = std over time along each rollout, mean over rollouts
    (`energy_drift`, sigma_H); `spread` = std across the B start states of H_0; `ratio` =
    drift / spread; `end_change` = mean |H_T - H_0| and `end_ratio` = end_change / spread
    (unbiased stds; NaN ratios where the spread is 0)."""
    e = energies.double()
    drift = energy_drift(e)
    spread = float(e[0].std(unbiased=True)) if e.shape[1] > 1 else float("nan")
    end = float((e[-1] - e[0]).abs().mean())
    ok = spread > 0
    return {"drift": drift, "spread": spread, "ratio": drift / spread if ok else float("nan"),
            "end_change": end, "end_ratio": end / spread if ok else float("nan")}


# ----------------------------------------------------------------------------- polynomial read-out
def polynomial_features(x: np.ndarray, degree: int) -> np.ndarray:
    """Every monomial of the columns of x (N, D) of degree 1..degree, no constant: the columns
    of scikit-learn's PolynomialFeatures(degree, include_bias=False), in its order."""
    cols = [np.prod(x[:, list(c)], 1) for d in range(1, degree + 1)
            for c in itertools.combinations_with_replacement(range(x.shape[1]), d)]
    return np.stack(cols, 1) if cols else np.zeros((len(x), 0))


def n_polynomial_features(dims: int, degree: int) -> int:
    """Columns of `polynomial_features` for `dims` inputs: C(dims + degree, degree) - 1."""
    return math.comb(dims + degree, degree) - 1


POLY_ALPHAS = (1e-5, 1e-4, 1e-3, 1e-2, 1e-1, 1.0, 10.0, 100.0, 1000.0)


def poly_readout(x_fit: np.ndarray, y_fit: np.ndarray, x_test: np.ndarray, degree: int = 3,
                 max_dims: int = 16, max_features: int | None = None, groups: np.ndarray | None = None,
                 alphas=POLY_ALPHAS) -> tuple[np.ndarray, dict]:
    """A polynomial read-out y ~ poly(x) (the regression half of SyMetric, Higgins et al. 2021):
      1. standardise x (mean and std of the fit rows);
      2. PCA to k <= max_dims components (fit rows), each scaled to unit variance; k is also
         lowered until the polynomial has at most `max_features` columns (default: half the
         fit rows, and at most 2000: with more monomials than rows / 2 the noise directions of
         the latent are fitted too), and components with no variance are dropped;
      3. every monomial of degree 1..degree of the k components (`polynomial_features`); for
         degree > 1 the test rows' components are first clipped to the fit rows' range, since a
         polynomial explodes outside the range it was fit on (`test_clipped`: the share of test
         rows with a component outside it, at any degree);
      4. ridge regression on the standardised monomials (`ridge_fit`), its alpha chosen from
         `alphas` by 2-fold cross-validation on the fit rows (split by `groups`, e.g. episode
         ids, when there are 2 or more of them, else into a first and second half), pooled R^2.
    x_fit (N, D), y_fit (N, K), x_test (M, D) -> predictions (M, K) and what was fitted."""
    mu, sd = x_fit.mean(0), x_fit.std(0) + 1e-6
    zf, zt = (x_fit - mu) / sd, (x_test - mu) / sd
    _, s, vt = np.linalg.svd(zf, full_matrices=False)
    keep = int((s > 1e-6 * max(s[0], 1e-12)).sum()) if len(s) else 0
    k = max(1, min(max_dims, keep))
    max_features = min(2000, len(zf) // 2) if max_features is None else max_features
    while k > 1 and n_polynomial_features(k, degree) > max_features:
        k -= 1
    scale = s[:k] / np.sqrt(len(zf)) + 1e-12
    pf, pt = zf @ vt[:k].T / scale, zt @ vt[:k].T / scale
    lo, hi = pf.min(0), pf.max(0)
    outside = float(((pt < lo) | (pt > hi)).any(1).mean()) if len(pt) else 0.0
    if degree > 1:                                   # a polynomial explodes outside the range it was fit on
        pt = np.clip(pt, lo, hi)
    ff, ft = polynomial_features(pf, degree), polynomial_features(pt, degree)
    if groups is not None and len(np.unique(groups)) >= 2:
        ids = np.unique(groups)
        fold = np.isin(groups, ids[: len(ids) // 2])
    else:
        fold = np.arange(len(ff)) < len(ff) // 2
    scores = []
    for alpha in alphas:
        r2 = [r_squared(ridge_predict(ridge_fit(ff[a], y_fit[a], alpha), ff[b]), y_fit[b])
              for a, b in ((fold, ~fold), (~fold, fold))]
        scores.append(np.mean(r2))
    alpha = float(alphas[int(np.nanargmax(scores))]) if np.isfinite(scores).any() else float(alphas[-1])
    pred = ridge_predict(ridge_fit(ff, y_fit, alpha), ft)
    info = {"degree": int(degree), "pca_dims": int(k), "latent_dims": int(x_fit.shape[1]),
            "pca_variance": float((s[:k] ** 2).sum() / max((s ** 2).sum(), 1e-12)),
            "features": int(ff.shape[1]), "alpha": alpha, "fit_rows": int(len(ff)), "test_rows": int(len(ft)),
            "test_clipped": outside}
    return pred, info
