"""Metrics that a blur cannot fool (issue 15): on synthetic probe frames, foreground MSE ranks a
true prediction above a blur, and the position error ranks a sharp prediction at a slightly
wrong angle above a blur, which plain per-pixel MSE does not."""

import numpy as np
import torch

from dreamsac.envs.probe import Pendulum, Spring
from dreamsac.evaluation.metrics import background, foreground_mse, position_error, prediction_mse


def pendulum_frames(angles):
    env = Pendulum(0)
    return env, np.stack([env.draw(np.array([a])) for a in angles])     # (N, 64, 64, 3) uint8


def test_foreground_mse_ranks_truth_then_sharp_then_blur_and_plain_mse_does_not():
    rng = np.random.default_rng(0)
    angles = rng.uniform(-np.pi, np.pi, 200)
    env, frames = pendulum_frames(angles)
    bg = background(frames)
    truth = frames[:16][None]                                           # (1, H=16, ...)
    exact = torch.as_tensor(truth).float() / 255.0
    off = torch.as_tensor(pendulum_frames(angles[:16] + np.deg2rad(25))[1][None]).float() / 255.0
    blur = torch.as_tensor(frames.mean(0) / 255.0, dtype=torch.float32).expand_as(exact)   # the mean frame
    t = torch.as_tensor(truth)
    fg = {k: foreground_mse(v, t, bg).mean() for k, v in (("exact", exact), ("off", off), ("blur", blur))}
    assert fg["exact"] < 1e-12 < fg["off"] and fg["exact"] < fg["blur"]
    empty = torch.as_tensor(bg).expand_as(exact)                        # the background alone: a miss
    haze = (empty + 0.12).clamp(0, 1)                                   # a faint haze that clears the threshold
    miss, hazy = foreground_mse(empty, t, bg).mean(), foreground_mse(haze, t, bg).mean()
    assert hazy >= miss > fg["exact"]                                   # a haze cannot buy a lower score
    assert fg["blur"] >= 0.8 * miss and fg["off"] <= 2.05 * miss        # mean frame 0.90 of a miss; 25 deg off <= 2 misses
    plain = {k: prediction_mse(v, t)[1] for k, v in (("off", off), ("blur", blur))}
    assert plain["blur"] < plain["off"]          # the failure the metrics above exist for


def test_position_error_ranks_a_slightly_wrong_angle_above_a_blur():
    rng = np.random.default_rng(1)
    angles = rng.uniform(-np.pi, np.pi, 100)
    env, frames = pendulum_frames(angles)
    truth_pos = np.stack([env.body_positions(np.array([a])) for a in angles[:16]])[None]    # (1, H, 1, 2)
    sharp = pendulum_frames(angles[:16] + np.deg2rad(10))[1][None]
    blur = np.broadcast_to(frames.mean(0) / 255.0, (1, 16, 64, 64, 3))
    penalty = 2 * env.half_width
    e_true = position_error(env.locate(frames[:16][None]), truth_pos, penalty)
    e_sharp = position_error(env.locate(sharp), truth_pos, penalty)
    e_blur = position_error(env.locate(blur), truth_pos, penalty)
    assert e_true["error"].mean() < 0.02 and e_true["lost"].max() == 0
    assert abs(e_sharp["error"].mean() - 2 * np.sin(np.deg2rad(5))) < 0.03   # chord of 10 deg
    assert e_blur["lost"].min() == 1 and e_blur["error"].mean() == penalty
    assert e_true["error"].mean() < e_sharp["error"].mean() < e_blur["error"].mean()


def test_found_error_separates_a_faint_right_prediction_from_a_sharp_wrong_one():
    """A bob drawn in the right place but too faint to be found (half the steps) is lost there, so
    its penalised error is large, while its found bodies' error stays that of the truth; a sharp
    bob 30 degrees off is found everywhere and its found error is the chord. A blur finds nothing."""
    rng = np.random.default_rng(2)
    angles = rng.uniform(-np.pi, np.pi, 100)
    env, frames = pendulum_frames(angles)
    bg = background(frames)
    truth_pos = np.stack([env.body_positions(np.array([a])) for a in angles[:16]])[None]    # (1, H, 1, 2)
    right = frames[:16].astype(np.float32) / 255.0
    faint = right.copy()
    faint[::2] = 0.35 * right[::2] + 0.65 * bg                            # every other step: a faded bob
    wrong = pendulum_frames(angles[:16] + np.deg2rad(30))[1].astype(np.float32) / 255.0
    blur = np.broadcast_to(frames.mean(0) / 255.0, (16, 64, 64, 3))
    penalty = 2 * env.half_width
    e = {k: position_error(env.locate(v[None]), truth_pos, penalty) for k, v in
         (("faint", faint), ("wrong", wrong), ("blur", blur))}
    assert e["faint"]["lost"][::2].min() == 1 and e["faint"]["lost"][1::2].max() == 0
    chord = 2 * env.l * np.sin(np.deg2rad(15))                            # 30 degrees on a rod of length l
    assert np.nanmean(e["faint"]["found_error"]) < 0.02
    assert abs(np.nanmean(e["wrong"]["found_error"]) - chord) < 0.05 and e["wrong"]["lost"].max() == 0
    assert e["faint"]["error"].mean() > e["wrong"]["error"].mean()        # the penalised error ranks them the other way
    assert np.isnan(e["blur"]["found_error"]).all() and e["blur"]["lost"].min() == 1


def test_locate_reads_positions_through_a_rotated_camera():
    env = Spring(0)
    env.set_view(40.0, 1.3)
    q = np.array([0.4, -0.3])
    assert np.allclose(env.locate(env.draw(q))[0], q, atol=0.03)


# --- valid prediction time (issue 41): Botev et al.'s e_t and VPT -----------------------------

def test_normalised_frame_error_matches_a_hand_computation():
    """e_t = mean over one frame's pixels and channels of (truth - pred)^2, divided by that
    frame's mean(truth^2): per frame, not pooled over frames or sequences."""
    from dreamsac.evaluation.metrics import normalised_frame_error

    truth = np.zeros((1, 2, 2, 2, 3))                       # (B=1, T=2, h=2, w=2, C=3)
    pred = np.zeros_like(truth)
    truth[0, 0, 0, 0] = 1.0                                  # frame 0: one white pixel, 12 values
    pred[0, 0, 0, 0] = [0.5, 1.0, 1.0]                       # one channel off by 0.5
    truth[0, 1] = 0.5                                        # frame 1: flat grey
    pred[0, 1] = 0.4
    # frame 0: mean sq error 0.25 / 12, mean truth^2 3 / 12 -> 1/12; frame 1: 0.01 / 0.25 = 0.04
    np.testing.assert_allclose(normalised_frame_error(pred, truth), [[1 / 12, 0.04]], rtol=1e-12)
    # pooled over both frames it would be (0.25 / 12 + 0.01) / 2 / ((3 / 12 + 0.25) / 2) = 0.0617
    assert normalised_frame_error(torch.as_tensor(truth), torch.as_tensor(truth)).max() == 0.0


def test_vpt_is_the_first_exceedance_of_the_threshold():
    from dreamsac.evaluation.metrics import valid_prediction_time, vpt_summary

    e = np.array([[0.01, 0.02, 0.025, 0.03, 0.001, 0.5],     # = 0.025 is valid; first > at index 3
                  [0.04, 0.0, 0.0, 0.0, 0.0, 0.0],           # the first predicted frame already fails
                  [0.0, 0.0, 0.0, 0.0, 0.0, 0.024],          # never exceeded: the cap, 6
                  [0.0, 0.0, 0.0, 0.0, 0.0, np.nan]])        # NaN is not an exceedance
    assert valid_prediction_time(e).tolist() == [3, 0, 6, 6]
    assert valid_prediction_time(e, threshold=0.015).tolist() == [1, 0, 5, 6]   # a parameter
    assert valid_prediction_time(e[0]) == 3                                       # one sequence
    s = vpt_summary([3, 0, 6, 6], cap=6)
    assert s["median"] == 4.5 and s["q25"] == 2.25 and s["q75"] == 6 and s["iqr"] == 3.75
    assert s["capped_share"] == 0.5 and s["median_over_cap"] == 0.75 and s["per_sequence"] == [3, 0, 6, 6]


def _box_blur(x: np.ndarray, r: int) -> np.ndarray:
    """(T, h, w, 3) -> the mean over each pixel's (2r + 1)^2 neighbourhood (edges repeated)."""
    p = np.pad(x, ((0, 0), (r, r), (r, r), (0, 0)), mode="edge")
    h, w = x.shape[1:3]
    return np.mean([p[:, i:i + h, j:j + w] for i in range(2 * r + 1) for j in range(2 * r + 1)], 0)


def test_vpt_of_synthetic_frames_truth_gets_the_cap_blur_and_copy_get_zero():
    """A pendulum turning 0.25 rad per step (the bob moves every frame): the truth scores the
    cap, a 3 x 3 blur of the truth, the last context frame held still, and the mean frame all
    fail at the first predicted frame on the default (dark) frames, where mean(truth^2) ~ 0.025."""
    from dreamsac.evaluation.metrics import normalised_frame_error, valid_prediction_time

    H = 40
    env, frames = pendulum_frames(0.3 + 0.25 * np.arange(H + 1))
    frames = frames.astype(np.float64) / 255.0
    context, truth = frames[0], frames[1:]                   # frame 0 is the last context frame
    preds = {"truth": truth, "blur": _box_blur(truth, 1), "copy": np.broadcast_to(context, truth.shape),
             "mean_frame": np.broadcast_to(frames.mean(0), truth.shape)}
    vpt = {k: int(valid_prediction_time(normalised_frame_error(v, truth))) for k, v in preds.items()}
    assert vpt == {"truth": H, "blur": 0, "copy": 0, "mean_frame": 0}
    assert 0.02 < (truth ** 2).mean() < 0.03                  # the dark background's mean(truth^2)
    e_blur = normalised_frame_error(preds["blur"], truth)
    assert e_blur.min() > 0.04                                # a blur fails on every frame, not by chance
    # a half-way copy (the bob still where it was in half the frames) is no valid prediction either
    stale = truth.copy()
    stale[::2] = context
    assert valid_prediction_time(normalised_frame_error(stale, truth)) == 0


def test_vpt_threshold_depends_on_the_background():
    """The same 3 x 3 blur of the same motion on a grey background: mean(truth^2) is ten times
    larger, and the blur stays under 0.025 on every frame, so it gets the cap. Why evaluate
    reports mean(truth^2) beside VPT."""
    from dreamsac.evaluation.metrics import normalised_frame_error, valid_prediction_time

    _, frames = pendulum_frames(0.3 + 0.25 * np.arange(41))
    dark = np.all(frames == frames[0, 0, 0], -1, keepdims=True)     # the background's pixels
    grey = np.where(dark, 0.5, frames.astype(np.float64) / 255.0)[1:]
    assert (grey ** 2).mean() > 0.2
    assert valid_prediction_time(normalised_frame_error(_box_blur(grey, 1), grey)) == 40
