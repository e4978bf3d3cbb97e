import numpy as np
import pytest

from dreamsac.errors import ConfigError
from dreamsac.replay import Replay, windows


def step(t, first=False, last=False, ep=0):
    return {"image": np.full((2, 2, 3), t, np.uint8), "action": np.array([t], np.float32),
            "reward": np.float32(t), "is_first": np.bool_(first), "is_terminal": np.bool_(False),
            "is_last": np.bool_(last), "ep": np.int64(ep)}


def fill(replay, lengths, worker=0):
    t = 0
    for ep, n in enumerate(lengths):
        for i in range(n):
            replay.add(step(t, first=i == 0, last=i == n - 1, ep=ep), worker)
            t += 1


def test_chunks_are_contiguous_and_reset_at_episode_starts():
    replay = Replay(None, capacity=10_000, seed=0)
    fill(replay, [5, 3, 7])
    batch = replay.sample(256, 4)
    assert batch["image"].shape == (256, 4, 2, 2, 3)
    t = batch["action"][..., 0]                                  # global step index
    assert (np.diff(t, axis=1) == 1).all()                       # consecutive steps, no padding
    assert batch["is_first"][:, 0].all()                         # every chunk starts fresh
    ep = batch["ep"]
    changes = np.diff(ep, axis=1) != 0                           # crossing into the next episode ...
    assert (batch["is_first"][:, 1:][changes]).all()             # ... happens only at is_first
    assert t.min() == 0 and t.max() == 14                        # whole stream reachable


def test_chunks_can_cover_episodes_shorter_than_the_length():
    replay = Replay(None, capacity=10_000, seed=0)
    fill(replay, [3, 3, 3])
    batch = replay.sample(50, 8)
    assert (np.diff(batch["action"][..., 0], axis=1) == 1).all()
    with pytest.raises(ValueError, match="fewer than one chunk"):
        replay.sample(1, 10)


def test_ongoing_episode_is_sampled_and_capacity_evicts_oldest():
    replay = Replay(None, capacity=10, seed=0)
    fill(replay, [6, 6])
    replay.add(step(100, first=True, ep=9))
    replay.add(step(101, ep=9))
    assert len(replay) <= 10 + 6
    assert replay.episodes[0]["steps"]["ep"][0] == 1             # first episode evicted
    assert 101 in replay.sample(200, 2)["action"]


def test_disk_round_trip_keeps_finished_and_partial_episodes(tmp_path):
    replay = Replay(tmp_path, capacity=10_000, seed=0)
    fill(replay, [4, 5])
    replay.add(step(50, first=True, ep=7))
    replay.add(step(51, ep=7))
    replay.save_ongoing()
    assert len(list(tmp_path.glob("*.partial.npz"))) == 1
    again = Replay(tmp_path, capacity=10_000, seed=0)
    assert again.load() == 11
    assert sorted(int(e["steps"]["ep"][0]) for e in again.episodes) == [0, 1, 7]
    # the partial episode finishing replaces its partial file
    replay.add(step(52, last=True, ep=7))
    assert not list(tmp_path.glob("*.partial.npz"))
    assert len(list(tmp_path.glob("*.npz"))) == 3


def test_multiple_workers_keep_separate_episodes():
    replay = Replay(None, capacity=10_000, seed=0)
    for t in range(4):
        replay.add(step(t, first=t == 0, ep=0), worker=0)
        replay.add(step(100 + t, first=t == 0, ep=1), worker=1)
    eps = {int(e["steps"]["ep"][0]): [int(a[0]) for a in e["steps"]["action"]] for e in replay.episodes}
    assert eps == {0: [0, 1, 2, 3], 1: [100, 101, 102, 103]}


def test_windows_cut_prediction_windows_from_whole_episodes():
    """Each window starts at frame t of one episode: obs0 is frame t, actions t..t+H-1 lead to
    the truth frames t+1..t+H; with context C the C frames ending at t and the action into each
    (zeros before the first); the true states of the predicted frames; too short -> ConfigError."""
    def episode(e, length):  # frame t of episode e holds 10 e + t everywhere
        t = np.arange(length + 1)
        return {"image": np.broadcast_to((10 * e + t)[:, None, None, None], (length + 1, 2, 2, 3)).astype(np.uint8),
                "action": (10 * e + t[:-1, None]).astype(np.float32), "state": (10 * e + t[:, None]).astype(np.float32)}

    eps = [episode(0, 6), episode(1, 8)]
    win = windows(eps, 3, 4, np.random.default_rng(0), context=2)
    assert win["obs0"]["image"].shape == (4, 2, 2, 3) and win["actions"].shape == (4, 3, 1)
    assert win["truth"].shape == (4, 3, 2, 2, 3) and win["states"].shape == (4, 3, 1)
    start = win["obs0"]["image"][:, 0, 0, 0].astype(np.float32)
    np.testing.assert_array_equal(win["actions"][..., 0], start[:, None] + np.arange(3))
    np.testing.assert_array_equal(win["truth"][:, :, 0, 0, 0], start[:, None] + 1 + np.arange(3))
    np.testing.assert_array_equal(win["states"][..., 0], start[:, None] + 1 + np.arange(3))
    ctx = win["context"]
    np.testing.assert_array_equal(ctx["obs"]["image"][:, :, 0, 0, 0], start[:, None] + np.array([-1, 0]))
    np.testing.assert_array_equal(ctx["prev_actions"][:, 0, 0], 0)          # no action before the context
    np.testing.assert_array_equal(ctx["prev_actions"][:, 1, 0], start - 1)  # the action into frame t
    assert len({tuple(x) for x in win["actions"][..., 0]}) == 4               # drawn without replacement
    with pytest.raises(ConfigError, match="longer than the horizon 9"):
        windows(eps, 9, 2, np.random.default_rng(0))
