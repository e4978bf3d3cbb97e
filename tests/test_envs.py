"""Tests for dreamsac.envs (pixel DMC / Fetch envs, GL selection, vector envs).

Rendering uses shadows=False and few steps so the file runs in well under a minute.
"""

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))  # run from anywhere without installing the package

from dreamsac.envs import (  # noqa: E402
    T_ANNEAL, RendererUnavailable, ensure_gl, known_envs, make_env, make_vector_env, t_anneal_for)
from dreamsac.envs import gl  # noqa: E402
from dreamsac.envs.wrappers import rescale_action  # noqa: E402

DMC = "dmc:cartpole_swingup"


def run(env, actions):
    """Step through ``actions``; return lists of images, rewards and the step tuples."""
    images, rewards, steps = [], [], []
    for action in actions:
        step = env.step(action)
        images.append(step[0]["image"])
        rewards.append(step[1])
        steps.append(step)
    return images, rewards, steps


# --- names --------------------------------------------------------------------------

def test_t_anneal_for_table():
    """The paper's annealing duration by task (Supp. B.4): Fetch by name, DMC by domain."""
    assert t_anneal_for("dmc:walker_walk") == 5e5
    assert t_anneal_for("dmc:walker_run") == 5e5
    assert t_anneal_for("dmc:acrobot_swingup") == 2e5
    assert t_anneal_for("dmc:acrobot_swingup_sparse") == 2e5
    assert t_anneal_for("dmc:quadruped_escape") == 1e6
    assert t_anneal_for("dmc:humanoid_walk") == 1e6
    assert t_anneal_for("fetch:reach") == 2e5
    assert t_anneal_for("fetch:slide") == 1e6
    assert t_anneal_for("dmc:cartpole_swingup") == 5e5  # not in the table -> default
    assert t_anneal_for("dmc:humanoid_CMU_run", default=3.0) == 3.0  # a different domain
    assert t_anneal_for("unknown", default=123.0) == 123.0
    assert len(T_ANNEAL) == 10


def test_a_run_explores_with_the_tasks_t_anneal():
    """`explore.t_anneal: 0` means the task's: the runs layer fills it in (a copy), only for a
    run that explores; an explicit value and a run without exploration are left as they are."""
    from dreamsac.config import load_config
    from dreamsac.runs import task_config

    cfg = load_config(["tiny"], ["env.name=fetch:slide", "explore.kind=symmetry", "method=dreamsac"])
    filled = task_config(cfg)
    assert filled.explore.t_anneal == 1e6 and cfg.explore.t_anneal == 0.0
    assert task_config(load_config([], ["env.name=fetch:slide", "explore.kind=rnd", "explore.t_anneal=7"])
                       ).explore.t_anneal == 7.0
    plain = load_config([], ["env.name=fetch:slide"])
    assert task_config(plain) is plain

def test_known_envs_cover_suite_and_required_names():
    ensure_gl()
    from dm_control import suite

    names = known_envs()
    assert names == sorted(names)
    assert {f"dmc:{d}_{t}" for d, t in suite.ALL_TASKS} <= set(names)
    required = """cheetah_run acrobot_swingup hopper_hop hopper_stand walker_walk walker_stand
        walker_run humanoid_walk quadruped_run quadruped_escape reacher_hard reacher_easy
        cartpole_swingup cartpole_balance finger_spin pendulum_swingup cup_catch""".split()
    assert {f"dmc:{n}" for n in required} <= set(names)
    assert {"fetch:reach", "fetch:push", "fetch:slide"} <= set(names)


def test_unknown_name_lists_known_names():
    with pytest.raises(ValueError) as err:
        make_env("dmc:foo_bar")
    message = str(err.value)
    assert "unknown environment 'dmc:foo_bar'" in message
    assert "known:" in message and "dmc:cheetah_run" in message and "fetch:push" in message
    with pytest.raises(ValueError, match="known:"):
        make_vector_env("fetch:nope", 2)


# --- spaces ---------------------------------------------------------------------------

def test_dmc_spaces(make):
    env = make(DMC)
    image_space = env.observation_space["image"]
    assert list(env.observation_space.keys()) == ["image"]
    assert image_space.shape == (64, 64, 3) and image_space.dtype == np.uint8
    assert (image_space.low == 0).all() and (image_space.high == 255).all()
    assert env.action_space.shape == (1,) and env.action_space.dtype == np.float32
    assert (env.action_space.low == -1).all() and (env.action_space.high == 1).all()
    obs, info = env.reset()
    assert obs["image"].shape == (64, 64, 3) and obs["image"].dtype == np.uint8
    assert env.observation_space.contains(obs)
    obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
    assert env.observation_space.contains(obs) and isinstance(reward, float)
    assert not terminated and not truncated and "success" not in info
    assert env.physics.model.nu == 1 and type(env.unwrapped).__name__ == "DMCEnv"
    assert make("dmc:cartpole_swingup", size=32).reset()[0]["image"].shape == (32, 32, 3)


def test_fetch_spaces_and_goal(make):
    env = make("fetch:reach")
    assert set(env.observation_space.keys()) == {"image", "goal"}
    assert env.observation_space["image"].shape == (64, 64, 3)
    assert env.observation_space["goal"].shape == (3,)
    assert env.observation_space["goal"].dtype == np.float32
    assert env.action_space.shape == (4,) and env.action_space.dtype == np.float32
    obs, _ = env.reset()
    assert env.observation_space.contains(obs)
    assert obs["goal"].dtype == np.float32
    np.testing.assert_allclose(obs["goal"], env.unwrapped._env.goal, rtol=1e-6)
    obs, reward, _, _, info = env.step(np.ones(4, np.float32))
    assert env.observation_space.contains(obs) and reward in (-1.0, 0.0)
    assert isinstance(info["success"], float)


# --- actions ----------------------------------------------------------------------------

def test_rescale_action():
    low, high = np.array([0.0, -2.0, -np.inf]), np.array([1.0, 2.0, np.inf])
    np.testing.assert_allclose(rescale_action([-1, -1, -1], low, high), [0, -2, -1])
    np.testing.assert_allclose(rescale_action([1, 0, 0.5], low, high), [1, 0, 0.5])
    np.testing.assert_allclose(rescale_action([7, -9, 3], low, high), [1, -2, 1])  # clipped


@pytest.mark.slow
@pytest.mark.filterwarnings("ignore:`in1d` is deprecated:DeprecationWarning")  # dm_control quadruped
def test_out_of_range_actions_are_clipped(make):
    a, b = make(DMC, seed=1), make(DMC, seed=1)
    a.reset(), b.reset()
    for big, unit in [([5.0], [1.0]), ([-3.0], [-1.0])]:
        obs_a, r_a, *_ = a.step(np.array(big, np.float32))
        obs_b, r_b, *_ = b.step(np.array(unit, np.float32))
        assert r_a == r_b and np.array_equal(obs_a["image"], obs_b["image"])
    quadruped = make("dmc:quadruped_run")  # bounds are not all [-1, 1]: [-1, 1.1] etc.
    quadruped.reset()
    quadruped.step(np.ones(12, np.float32))
    np.testing.assert_allclose(quadruped.physics.data.ctrl, quadruped.physics.model.actuator_ctrlrange[:, 1])


def test_dense_reward_variant(make):
    env = make("fetch:reach", reward_type="dense")
    env.reset()
    _, reward, *_ = env.step(np.zeros(4, np.float32))
    assert reward < 0 and reward not in (-1.0, 0.0)
    with pytest.raises(ValueError):
        make("fetch:reach", reward_type="shaped")


# --- repeat, time limit, episode stats ---------------------------------------------------

def test_repeat_sums_rewards_and_renders_last_frame(make):
    env1, env2 = make(DMC, seed=3, repeat=1), make(DMC, seed=3)  # default repeat is 2
    first1, first2 = env1.reset()[0]["image"], env2.reset()[0]["image"]
    assert np.array_equal(first1, first2)
    actions = [np.array([a], np.float32) for a in (1.0, -0.5, 0.7)]
    images1, rewards1, _ = run(env1, [a for a in actions for _ in range(2)])
    images2, rewards2, _ = run(env2, actions)
    np.testing.assert_allclose(rewards2, np.add(rewards1[0::2], rewards1[1::2]), rtol=1e-12)
    assert all(np.array_equal(i1, i2) for i1, i2 in zip(images1[1::2], images2))
    assert not np.array_equal(images2[0], images2[-1])


def test_default_time_limits(make):
    assert make(DMC).time_limit == 500
    assert make(DMC, repeat=4).time_limit == 250
    assert make("fetch:reach").time_limit == 50
    assert make(DMC, time_limit=7).time_limit == 7


@pytest.mark.slow
def test_dmc_truncates_at_500_steps_with_episode_stats(make):
    env = make(DMC)
    env.reset(seed=0)
    rewards = []
    for step in range(1, 501):
        _, reward, terminated, truncated, info = env.step(np.array([0.3], np.float32))
        rewards.append(reward)
        assert not terminated and truncated == (step == 500)
        assert ("episode_return" in info) == (step == 500)
    assert info["episode_length"] == 500
    assert info["episode_return"] == pytest.approx(sum(rewards), rel=1e-12)


def test_time_limit_override_and_stats_reset(make):
    env = make(DMC, time_limit=5)
    for _ in range(2):  # stats restart with each episode
        env.reset()
        _, rewards, steps = run(env, [np.zeros(1, np.float32)] * 5)
        assert [s[3] for s in steps] == [False] * 4 + [True]
        assert steps[-1][4]["episode_length"] == 5
        assert steps[-1][4]["episode_return"] == pytest.approx(sum(rewards))


@pytest.mark.slow
def test_fetch_success_info(make):
    env = make("fetch:reach", time_limit=30)
    raw = env.unwrapped._env
    obs, _ = env.reset(seed=0)
    successes = []
    for _ in range(30):  # proportional controller towards the goal (privileged state)
        delta = obs["goal"] - raw._get_obs()["achieved_goal"]
        obs, reward, terminated, truncated, info = env.step(
            np.append(np.clip(10 * delta, -1, 1), 0).astype(np.float32))
        assert info["success"] in (0.0, 1.0) and info["success"] == float(reward == 0.0)
        successes.append(info["success"])
    assert successes[0] == 0.0 and successes[-1] == 1.0
    assert truncated and info["episode_length"] == 30 and not terminated


# --- seeding, shadows -----------------------------------------------------------------------

@pytest.mark.slow
def test_seeding_is_deterministic(make):
    def first_image(seed, **kw):
        return make("dmc:reacher_easy", seed=seed, **kw).reset()[0]["image"]

    assert np.array_equal(first_image(3), first_image(3))
    assert not np.array_equal(first_image(3), first_image(4))
    env = make("dmc:reacher_easy", seed=0)
    env.reset()
    assert np.array_equal(env.reset(seed=3)[0]["image"], first_image(3))

    def goal(seed):
        return make("fetch:reach", seed=seed).reset()[0]["goal"]

    assert np.array_equal(goal(5), goal(5)) and not np.array_equal(goal(5), goal(6))


@pytest.mark.slow
def test_shadows_change_dmc_images(make):
    on = make("dmc:walker_walk", shadows=True).reset()[0]["image"]
    off = make("dmc:walker_walk", shadows=False).reset()[0]["image"]
    assert not np.array_equal(on, off)


# --- OpenGL ----------------------------------------------------------------------------------

def _python(code, **env_overrides):
    env = {k: v for k, v in os.environ.items() if k not in ("MUJOCO_GL", gl.CACHE_VAR)}
    env.update(env_overrides)
    return subprocess.run([sys.executable, "-c", code], cwd=ROOT, env=env,
                          capture_output=True, text=True, timeout=120)


def test_ensure_gl_bogus_backend_error():
    proc = _python("from dreamsac.envs import ensure_gl; ensure_gl()", MUJOCO_GL="bogus")
    assert proc.returncode != 0
    assert "RendererUnavailable" in proc.stderr and "MUJOCO_GL=bogus" in proc.stderr
    assert "apt-get install libegl1 libgl1-mesa-dri" in proc.stderr
    assert "libosmesa6" in proc.stderr


def test_ensure_gl_uses_cache(monkeypatch):
    def no_probe(backend):
        raise AssertionError("probed despite cache")

    monkeypatch.setattr(gl, "_probe", no_probe)
    monkeypatch.delenv("MUJOCO_GL", raising=False)
    monkeypatch.setenv(gl.CACHE_VAR, "egl")
    assert ensure_gl() == "egl" and os.environ["MUJOCO_GL"] == "egl"
    monkeypatch.setattr(gl, "_probe", lambda backend: "it broke")
    monkeypatch.setenv("MUJOCO_GL", "osmesa")  # differs from the cache: probed again
    with pytest.raises(RendererUnavailable, match="MUJOCO_GL=osmesa: it broke"):
        ensure_gl()


@pytest.mark.slow
def test_no_egl_noise_at_exit_without_close():
    code = ("from dreamsac.envs import make_env\n"
            "for name in ['dmc:cartpole_swingup', 'fetch:reach']:\n"
            "    make_env(name, shadows=False).reset()\n"
            "print('ok')\n")
    proc = _python(code)
    assert proc.returncode == 0 and proc.stdout.strip() == "ok", proc.stderr
    assert "Error" not in proc.stderr and "Traceback" not in proc.stderr, proc.stderr


# --- vector envs --------------------------------------------------------------------------------

@pytest.mark.slow
def test_vector_env_parallel_autoreset_next_step():
    venv = make_vector_env("fetch:reach", 2, seed=10, time_limit=3, shadows=False)
    try:
        assert type(venv).__name__ == "AsyncVectorEnv" and venv.num_envs == 2
        obs, _ = venv.reset()
        assert obs["image"].shape == (2, 64, 64, 3) and obs["image"].dtype == np.uint8
        assert obs["goal"].shape == (2, 3)
        for i in range(2):  # env i is seeded with seed + i
            single = make_env("fetch:reach", seed=10 + i, shadows=False)
            np.testing.assert_array_equal(obs["goal"][i], single.reset()[0]["goal"])
            single.close()
        actions = venv.action_space.sample()  # (2, 4)
        returns = np.zeros(2)
        for t in range(3):
            obs, reward, terminated, truncated, infos = venv.step(actions)
            returns += reward
            assert infos["_success"].all() and infos["success"].shape == (2,)
            assert list(truncated) == [t == 2] * 2 and not terminated.any()
        assert infos["_episode_return"].all()
        np.testing.assert_allclose(infos["episode_return"], returns)
        np.testing.assert_array_equal(infos["episode_length"], [3, 3])
        last_goal = obs["goal"]
        obs, reward, terminated, truncated, infos = venv.step(actions)  # the autoreset step
        assert list(reward) == [0, 0] and not terminated.any() and not truncated.any()
        assert "episode_return" not in infos and not infos.get("_success", np.zeros(2)).any()
        assert not np.array_equal(obs["goal"], last_goal)  # new episode, new goal
        obs, reward, *_ , infos = venv.step(actions)
        assert (reward != 0).all() and infos["_success"].all()
    finally:
        venv.close()


def test_vector_env_sequential():
    venv = make_vector_env(DMC, 1, shadows=False)
    try:
        assert type(venv).__name__ == "SyncVectorEnv"
        assert venv.reset()[0]["image"].shape == (1, 64, 64, 3)
    finally:
        venv.close()


# --- probe options: body size, background, the DM suite's setting ------------------------

PROBE_NAMES = ["probe:pendulum", "probe:spring", "probe:two_body"]


def probe_frames(env, steps=60, episodes=2, seed=12345, zero=True):
    """Frames of `episodes` episodes (a = 0, or uniform-random actions)."""
    rng = np.random.default_rng(seed)
    out = []
    for e in range(episodes):
        obs, _ = env.reset(seed=seed + e)
        out.append(obs["image"])
        for _ in range(steps):
            a = np.zeros(env.action_space.shape) if zero else rng.uniform(-1, 1, env.action_space.shape)
            out.append(env.step(a)[0]["image"])
    return np.stack(out)


def test_probe_name_options_parse_and_each_bad_one_is_one_clear_line():
    from dreamsac.envs.registry import base_env_name, parse_env_name

    assert parse_env_name("probe:spring") == ("probe:spring", {})
    assert parse_env_name("probe:spring?radius=0.8,bg=grey") == ("probe:spring", {"radius": "0.8", "bg": "grey"})
    assert parse_env_name("probe:pendulum?params=dm&bg=0.5") == ("probe:pendulum", {"params": "dm", "bg": "0.5"})
    assert base_env_name("probe:two_body?radius=0.5") == "probe:two_body"
    bad = {"probe:spring?radius=abc": "radius must be a number > 0", "probe:spring?radius=0": "radius must be",
           "probe:spring?radius=inf": "radius must be", "probe:spring?bg=pink": "bg must be dark, grey",
           "probe:spring?bg=1.5": "bg must be a number in [0, 1]", "probe:spring?params=hgn": "params must be one of",
           "probe:spring?mass=2": "unknown env option 'mass'", "probe:spring?radius": "is not key=value",
           "probe:spring?radius=1,radius=2": "given twice", "dmc:cartpole_swingup?radius=1": "for the probes only",
           "probe:nope?radius=1": "unknown environment 'probe:nope'"}
    for name, match in bad.items():
        with pytest.raises(ValueError) as err:
            make_env(name)
        assert match in str(err.value) and "\n" not in str(err.value), name
    with pytest.raises(ValueError, match="radius must be"):   # checked before any worker starts
        make_vector_env("probe:spring?radius=-1", 2)
    with pytest.raises(ValueError, match="contradicts"):
        make_env("probe:spring?radius=0.5", radius=0.6)


@pytest.mark.parametrize("name", PROBE_NAMES)
def test_probe_default_options_draw_the_default_frames(make, name):
    """Options at their defaults change nothing (datasets collected before them stay valid)."""
    plain = make(name, seed=3, size=32)
    explicit = make(f"{name}?params=default,bg=dark,radius={plain.unwrapped.body_radius}", seed=3, size=32)
    np.testing.assert_array_equal(probe_frames(plain, 20, 1, zero=False), probe_frames(explicit, 20, 1, zero=False))
    s = plain.unwrapped.settings()
    assert s["params"] == "default" and s["background"] == [24, 28, 40]
    assert s["half_width"] == type(plain.unwrapped).half_width


@pytest.mark.parametrize("name, radius", [("probe:pendulum", 0.6), ("probe:spring", 0.8), ("probe:two_body", 0.55)])
def test_probe_radius_option_reaches_hgn_like_sizes_inside_the_frame(make, name, radius):
    """The suggested HGN-like radii cover >= 10% of a 32x32 frame (true background, a = 0),
    the defaults < 3%; the frame grows to reach + radius so that no body is cut, and the
    read-out still finds every body where it is."""
    from dreamsac.envs.probe import foreground_fraction

    small, big = make(name, seed=0, size=32), make(f"{name}?radius={radius}", seed=0, size=32)
    u = big.unwrapped
    assert u.radius == radius and u.half_width == pytest.approx(max(type(u).half_width, u.reach + radius))
    fs, fb = probe_frames(small), probe_frames(big)
    assert foreground_fraction(fs, background=small.unwrapped.background_image()) < 0.03
    assert foreground_fraction(fb, background=u.background_image()) >= 0.10
    # no body is cut by the frame's edge: the whole disc is drawn (within a pixel's rounding)
    for _ in range(30):
        _, _, _, _, info = big.step(np.zeros(big.action_space.shape))
        pos = u.body_positions(info["state"][:u.dim])
        assert (np.abs(pos) + radius <= u.half_width + 1e-9).all()
    big.reset(seed=4)
    frames, states = [], []
    for _ in range(10):
        obs, _, _, _, info = big.step(np.zeros(big.action_space.shape))
        frames.append(obs["image"])
        states.append(u.body_positions(info["state"][:u.dim]))
    found = u.locate(np.stack(frames))
    ok = ~np.isnan(found).any(-1)                       # two_body's discs may overlap and hide one
    assert ok.mean() > 0.8
    assert np.abs(found - np.stack(states))[ok].max() < 2 * u.half_width / 32


@pytest.mark.parametrize("name", PROBE_NAMES)
def test_probe_grey_background_keeps_the_bodies_apart(make, name):
    """bg=grey is the DM suite's colour, bg=0.5 a grey level: mean(frame^2) rises from ~0.02 to
    ~0.13 and ~0.25 (VPT divides by it), and the read-out still tells every body from it."""
    dark, grey, mid = (make(f"{name}?bg={bg}", seed=1, size=32) for bg in ("dark", "grey", "0.5"))
    assert grey.unwrapped.settings()["background"] == [82, 89, 94]
    assert mid.unwrapped.settings()["background"] == [128, 128, 128]
    m2 = [((probe_frames(e, 30, 1) / 255.0) ** 2).mean() for e in (dark, grey, mid)]
    assert m2[0] < 0.03 and 0.11 < m2[1] < 0.17 and 0.24 < m2[2] < 0.29
    fd, fg = probe_frames(dark, 30, 1), probe_frames(grey, 30, 1)
    np.testing.assert_array_equal(dark.unwrapped.locate(fd), grey.unwrapped.locate(fg))  # same bodies, same read-out
    assert not np.isnan(grey.unwrapped.locate(fg)[:, 0]).any()
    assert make(f"{name}?bg=gray").unwrapped.settings()["background"] == [82, 89, 94]


def test_probe_dm_setting_matches_the_dm_suites_parameters(make):
    """params=dm: dm_hamiltonian_dynamics_suite's PENDULUM (m 0.5, l 1, g 3), MASS_SPRING
    (m 0.5, k 2) and TWO_BODY (m 1, G 1); radius sqrt(m / pi); its canvas; its grey; dt 0.05;
    its initial-state distributions; energy conserved with a = 0; gravity x1.5 still applies."""
    pend = make("probe:pendulum?params=dm", size=32)
    s = pend.unwrapped.settings()
    assert (s["m"], s["l"], s["g"], s["dt"]) == (0.5, 1.0, 3.0, 0.05) and s["background"] == [82, 89, 94]
    assert s["radius"] == pytest.approx(np.sqrt(0.5 / np.pi)) and s["half_width"] == pytest.approx(1 + s["radius"])
    spring = make("probe:spring?params=dm", size=32)
    s = spring.unwrapped.settings()
    assert (s["m"], s["k"]) == (0.5, 2.0) and s["half_width"] == pytest.approx(1 + np.sqrt(0.5 / np.pi))
    two = make("probe:two_body?params=dm", size=32)
    s = two.unwrapped.settings()
    assert (s["m1"], s["G"], s["half_width"]) == (1.0, 1.0, 2.75) and s["radius"] == pytest.approx(np.sqrt(1 / np.pi))
    for seed in range(20):
        _, info = pend.reset(seed=seed)
        assert 1.3 <= np.linalg.norm(info["state"]) <= 2.3
        _, info = spring.reset(seed=seed)
        q, p = info["state"][:2], info["state"][2:]
        assert 0.1 <= np.linalg.norm(np.concatenate([q, p / np.sqrt(2 * 0.5)])) <= 1.0
        _, info = two.reset(seed=seed)
        x1, v1 = info["state"][:2], info["state"][4:6]
        assert ((0.5 <= x1) & (x1 <= 1.5)).all() and np.allclose(info["state"][2:4], -x1)
        assert np.linalg.norm(v1) == pytest.approx(0.5 / np.sqrt(np.linalg.norm(x1)))
        assert abs(v1 @ x1) < 1e-12                                           # circular: v perpendicular to x
    for env in (pend, spring, two):
        _, info = env.reset(seed=0)
        e0 = info["energy"]
        es = [env.step(np.zeros(env.action_space.shape))[4]["energy"] for _ in range(100)]
        assert max(abs(e - e0) for e in es) < 1e-6 * max(1.0, abs(e0))
    heavy = make("probe:pendulum?params=dm", variant="gravity", split="test")
    _, info = heavy.reset(seed=0)
    assert heavy.unwrapped.g == pytest.approx(4.5) and info["variant"]["gravity_scale"] == 1.5
    assert make("probe:pendulum?params=dm,bg=dark").unwrapped.settings()["background"] == [24, 28, 40]


def test_probe_options_reach_the_config_variants_and_vector_envs():
    """The options live in env.name: config.yaml records them, from_config and every variant
    lookup see them."""
    from dreamsac.config import load_config
    from dreamsac.envs import from_config, variants_for

    cfg = load_config(["tiny"], ["env.name=probe:spring?radius=0.8,bg=grey", "env.size=32"])
    assert cfg.env.name == "probe:spring?radius=0.8,bg=grey"
    env = from_config(cfg)
    try:
        assert tuple(env.get_attr("radius")) == (0.8,) and tuple(env.get_attr("background")) == ((82, 89, 94),)
        assert env.observation_space["image"].shape == (1, 32, 32, 3)
    finally:
        env.close()
    assert variants_for("probe:pendulum?radius=0.6") == variants_for("probe:pendulum")
    assert "gravity" in variants_for("probe:pendulum?params=dm")
    assert t_anneal_for("probe:pendulum?params=dm") == t_anneal_for("probe:pendulum")


def test_foreground_fraction_is_the_evaluations_rule(make):
    """envs' numpy foreground_fraction = evaluation.metrics' background (median) and its tol 0.1."""
    from dreamsac.envs.probe import foreground_fraction
    from dreamsac.evaluation.metrics import background

    frames = probe_frames(make("probe:pendulum?radius=0.5", size=32), 40, 2, zero=False)
    mask = np.abs(frames / 255.0 - background(frames)).max(-1) > 0.1
    assert foreground_fraction(frames) == pytest.approx(mask.mean())
