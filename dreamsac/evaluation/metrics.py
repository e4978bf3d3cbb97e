"""The paper's evaluation quantities as functions of tensors (paper §4, Supp. E, F).

    open_loop        condition on one real frame (or C context frames), roll the prior out with
                     the recorded actions, decode: predicted frames (B, H, h, w, 3) in [0, 1]
    prediction_mse   mean squared error per pixel on [0, 1] intensities, per step (H,) and mean
    energy_drift     sigma_H = std over time of H_phi(z_t), averaged over rollouts (Supp. F)
    invariance       mean latent distance across views of one state / across states in one view
    pearson          linear correlation (learned H vs true energy on the probes)
"""

from __future__ import annotations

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
    post, _ = wm.dynamics.observe(wm.embed(obs), prev_actions, is_first)
    return wm.dynamics.mode({k: v[:, -1] for k, v in post.items()})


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
def energy_rollout(wm, state: dict, actions: torch.Tensor, integrator: str) -> torch.Tensor:
    """H_phi(z_t) for t = 0..H along `rollout` with actions (B, H, A) -> (H+1, B)."""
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
