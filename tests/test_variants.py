"""OOD variants (dreamsac.envs.variants): each changes what it says, read back from the physics,
and nothing else; train and test never overlap. Physics probes: energy and work balance."""

import numpy as np
import pytest

from dreamsac.envs import VARIANTS, make_env, variants_for
from dreamsac.envs.variants import (DIST_RANGE, FETCH_REACH_RADIUS, MODEL_FIELDS, REACHER_RADIUS,
                                    cache_model_defaults, dist_band)


def _mujoco():
    """mujoco, imported after ensure_gl has chosen the GL backend (not at collection time)."""
    from dreamsac.envs import ensure_gl

    ensure_gl()
    import mujoco

    return mujoco


def arrays(env):
    return cache_model_defaults(env.unwrapped.mj_model)


def changed_fields(a, b):
    return {f for f in MODEL_FIELDS if not np.array_equal(a[f], b[f])}


# --- names and errors --------------------------------------------------------------------

def test_unknown_or_undefined_variant_names_the_valid_ones():
    with pytest.raises(ValueError, match="known variants: view, goal, objects"):
        make_env("dmc:walker_walk", variant="wind")
    with pytest.raises(ValueError) as err:
        make_env("dmc:walker_walk", variant="heavy")
    assert "not defined for dmc:walker_walk" in str(err.value)
    assert "dist" in str(err.value) and "gravity" in str(err.value)
    with pytest.raises(ValueError, match="valid splits: train, test"):
        make_env("dmc:walker_walk", variant="gravity", split="val")
    assert set(variants_for("dmc:walker_walk")) == {"view", "gravity", "friction", "dist"}
    assert set(variants_for("fetch:push")) == {"view", "objects", "gravity", "friction", "heavy"}
    assert set(variants_for("probe:spring")) == {"view"}


# --- single-parameter shifts -------------------------------------------------------------

@pytest.mark.slow
@pytest.mark.parametrize("name", ["dmc:walker_walk", "fetch:push"])
def test_gravity_and_friction_scale_only_their_field(make, name):
    plain = arrays(make(name))
    for variant, field, factor in [("gravity", "opt.gravity", 1.5), ("friction", "geom_friction", 2.0)]:
        train, test = make(name, variant=variant, split="train"), make(name, variant=variant, split="test")
        _, info = test.reset(seed=0)
        train.reset(seed=0)
        assert info["variant"]["name"] == variant and info["variant"]["split"] == "test"
        a, b = arrays(train), arrays(test)
        assert changed_fields(plain, a) == set()
        assert changed_fields(plain, b) == {field}
        np.testing.assert_allclose(b[field], factor * plain[field])
    g = make(name, variant="gravity", split="test")
    _, info = g.reset(seed=0)
    assert info["variant"]["gravity"][2] == pytest.approx(1.5 * plain["opt.gravity"][2])
    assert plain["opt.gravity"][2] == pytest.approx(-9.81)


@pytest.mark.slow
def test_heavy_block_mass_and_inertia(make):
    mujoco = _mujoco()
    plain = arrays(make("fetch:push"))
    body = mujoco.mj_name2id(make("fetch:push").unwrapped.mj_model, mujoco.mjtObj.mjOBJ_BODY, "object0")
    for split, mass in [("train", 2.0), ("test", 10.0)]:
        env = make("fetch:push", variant="heavy", split=split)
        _, info = env.reset(seed=1)
        now = arrays(env)
        assert info["variant"]["block_mass"] == mass == now["body_mass"][body]
        np.testing.assert_allclose(now["body_inertia"][body], plain["body_inertia"][body] * mass / 2.0)
        others = np.arange(len(now["body_mass"])) != body
        np.testing.assert_array_equal(now["body_mass"][others], plain["body_mass"][others])
        assert changed_fields(plain, now) <= {"body_mass", "body_inertia"}
    assert plain["body_mass"][body] == 2.0


@pytest.mark.slow
def test_dist_train_and_test_never_overlap_and_read_back(make):
    mujoco = _mujoco()
    torso = None
    seen = {}
    for split in ("train", "test"):
        env = make("dmc:cheetah_run", variant="dist", split=split)
        model = env.unwrapped.mj_model
        plain = env.unwrapped.model_defaults
        torso = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "torso")
        factors = []
        for i in range(60):
            _, info = env.reset(seed=i) if i == 0 else env.reset()
            v = info["variant"]
            k = (v["torso_mass_scale"], v["damping_scale"], v["friction_scale"])
            factors.append(k)
            assert model.body_mass[torso] == pytest.approx(plain["body_mass"][torso] * k[0])
            np.testing.assert_allclose(model.dof_damping, plain["dof_damping"] * k[1])
            np.testing.assert_allclose(model.geom_friction, plain["geom_friction"] * k[2])
            others = np.arange(model.nbody) != torso
            np.testing.assert_array_equal(model.body_mass[others], plain["body_mass"][others])
        seen[split] = np.array(factors)                                   # (60, 3)
        lo, hi = dist_band(split)
        assert (seen[split] >= lo).all() and (seen[split] <= hi).all()
        assert len(np.unique(seen[split][:, 0])) == 60                    # resampled every reset
    assert seen["train"].max() < seen["test"].min()
    assert DIST_RANGE[0] <= seen["train"].min() and seen["test"].max() <= DIST_RANGE[1]


# --- goals, objects, views ---------------------------------------------------------------

@pytest.mark.slow
def test_reacher_goal_radii_fall_in_their_bands(make):
    for split, (lo, hi) in [("train", (0.05, 0.5 * REACHER_RADIUS)), ("test", (0.8 * REACHER_RADIUS, REACHER_RADIUS))]:
        env = make("dmc:reacher_easy", variant="goal", split=split)
        for i in range(20):
            _, info = env.reset(seed=i)
            xy = env.unwrapped.physics.named.model.geom_pos["target"][:2]
            r = float(np.linalg.norm(xy))
            assert lo <= r <= hi
            assert r == pytest.approx(info["variant"]["goal_radius"])
            # the reward reads the moved target: finger-to-target distance is recomputed
            finger = env.unwrapped.physics.named.data.geom_xpos["finger"][:2]
            assert env.unwrapped.physics.finger_to_target_dist() == pytest.approx(np.linalg.norm(finger - xy), abs=1e-6)


@pytest.mark.slow
def test_fetch_reach_goal_radii_and_observed_goal(make):
    for split, (lo, hi) in [("train", (0.0, 0.5 * FETCH_REACH_RADIUS)), ("test", (0.8 * FETCH_REACH_RADIUS, FETCH_REACH_RADIUS))]:
        env = make("fetch:reach", variant="goal", split=split)
        for i in range(5):
            obs, info = env.reset(seed=i)
            center = env.unwrapped.goal_center
            r = float(np.linalg.norm(obs["goal"] - center))
            assert lo <= r <= hi + 1e-6
            assert r == pytest.approx(info["variant"]["goal_radius"], abs=1e-6)
            np.testing.assert_allclose(env.unwrapped._env.goal, obs["goal"], atol=1e-6)


def _visible_blocks(env) -> int:
    """Blocks whose geoms appear in a segmentation render from the env's own camera."""
    mujoco = _mujoco()
    inner = env.unwrapped._env
    model, data = inner.model, inner.data
    cam = inner.mujoco_renderer._get_viewer("rgb_array").cam
    with mujoco.Renderer(model, 64, 64) as r:
        r.enable_segmentation_rendering()
        r.update_scene(data, camera=cam)
        seg = r.render()[..., 0]                                   # (64, 64) geom ids
    names = {mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, g) for g in np.unique(seg) if g >= 0}
    return sum(1 for n in names if n and n.startswith("object"))


@pytest.mark.slow
def test_objects_variant_renders_three_blocks(make):
    one = make("fetch:push", variant="objects", split="train")
    three = make("fetch:push", variant="objects", split="test")
    _, info1 = one.reset(seed=3)
    obs3, info3 = three.reset(seed=3)
    assert info1["variant"]["objects"] == 1 and info3["variant"]["objects"] == 3
    assert _visible_blocks(one) == 1 and _visible_blocks(three) == 3
    data = three.unwrapped._env.data
    xy = [data.body(f"object{i}").xpos[:2].copy() for i in range(3)]
    assert min(np.linalg.norm(xy[i] - xy[j]) for i in range(3) for j in range(i)) >= 0.079
    obs3, *_ = three.step(np.zeros(4, np.float32))
    assert obs3["image"].shape == (64, 64, 3)


@pytest.mark.slow
def test_view_moves_the_camera_and_nothing_else(make):
    train = make("dmc:reacher_easy", variant="view", split="train")
    test = make("dmc:reacher_easy", variant="view", split="test")
    azimuths = []
    for i in range(10):
        o1, i1 = train.reset(seed=i)
        o2, i2 = test.reset(seed=i)
        assert i1["variant"]["camera_azimuth"] == 0.0 and i1["variant"]["camera_elevation"] == 15.0
        azimuths.append(i2["variant"]["camera_azimuth"])
        np.testing.assert_array_equal(train.unwrapped.physics.data.qpos, test.unwrapped.physics.data.qpos)
    assert all(0 <= a <= 90 for a in azimuths) and np.std(azimuths) > 10
    assert np.abs(o1["image"].astype(int) - o2["image"]).mean() > 1.0
    assert changed_fields(arrays(train), arrays(test)) == set()


def test_every_variant_is_documented_in_the_table():
    from pathlib import Path

    doc = (Path(__file__).resolve().parents[1] / "docs" / "envs.md").read_text()
    for name, v in VARIANTS.items():
        assert f"| `{name}` |" in doc, name
        assert v.paper.split(",")[0] in doc


# --- physics probes ------------------------------------------------------------------------

@pytest.mark.parametrize("name", ["probe:pendulum", "probe:spring", "probe:two_body"])
def test_probe_conserves_energy_with_zero_action(make, name):
    env = make(name, seed=0)
    obs, info = env.reset(seed=0)
    assert obs["image"].shape == (64, 64, 3) and obs["image"].dtype == np.uint8
    e0 = info["energy"]
    energies = [env.step(np.zeros(env.action_space.shape, np.float32))[4]["energy"] for _ in range(200)]
    assert max(abs(e - e0) for e in energies) < 1e-6 * max(1.0, abs(e0))
    states = [info["state"], env.unwrapped._info()["state"]]
    assert not np.allclose(*states)                                    # it moved


@pytest.mark.parametrize("name", ["probe:pendulum", "probe:spring", "probe:two_body"])
def test_probe_gains_the_work_of_a_known_constant_force(make, name):
    """With a constant generalised force F, the work is F . (q_T - q_0) exactly."""
    env = make(name, seed=1)
    _, info = env.reset(seed=1)
    a = np.linspace(0.4, -0.7, env.action_space.shape[0]).astype(np.float32)
    q0, e0 = info["state"][:env.unwrapped.dim].copy(), info["energy"]
    for _ in range(100):
        _, _, _, _, info = env.step(a)
    q1 = info["state"][:env.unwrapped.dim]
    work = env.unwrapped.force_scale * a.astype(np.float64) @ (q1 - q0)
    assert abs(work) > 0.05
    assert info["energy"] - e0 == pytest.approx(work, abs=1e-6)
    assert info["work"] == pytest.approx(work, abs=1e-6)


def test_probe_view_and_gravity(make):
    train = make("probe:spring", variant="view", split="train")
    test = make("probe:spring", variant="view", split="test")
    o1, i1 = train.reset(seed=2)
    o2, i2 = test.reset(seed=2)
    np.testing.assert_array_equal(i1["state"], i2["state"])
    assert i1["variant"]["camera_rotation"] == 0.0 and i1["variant"]["camera_scale"] == 1.0
    assert 0.8 <= i2["variant"]["camera_scale"] <= 1.2 and 0 <= i2["variant"]["camera_rotation"] <= 90
    assert not np.array_equal(o1["image"], o2["image"])
    heavy = make("probe:pendulum", variant="gravity", split="test")
    _, info = heavy.reset(seed=0)
    assert heavy.unwrapped.g == pytest.approx(1.5 * 9.81) and info["variant"]["gravity"][2] == pytest.approx(-1.5 * 9.81)
    q, p = heavy.unwrapped.q, heavy.unwrapped.p
    assert info["energy"] == pytest.approx(p[0] ** 2 / 2 + 1.5 * 9.81 * (1 - np.cos(q[0])))
