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
