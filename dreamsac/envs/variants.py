"""Out-of-distribution variants of the environments (paper Supp. D.2).

`make_env(name, variant=V, split="train"|"test")` builds the task with variant V. Each variant
defines what `train` and `test` mean; `reset()` re-applies it (re-sampling where it samples) and
returns the values it applied in `info["variant"]`.

    view      camera azimuth 0 deg / elevation 15 deg (train), azimuth ~ U[0, 90] deg (test)
    goal      target radius in the inner 50% of the workspace radius (train), outer 20% (test)
    objects   FetchPush with 1 block (train), 3 blocks (test; the goal stays on block 0)
    gravity   default gravity (train), 1.5x (test)
    friction  default friction (train), 2.0x every geom's friction coefficients (test)
    heavy     Fetch block mass 2 kg (train), 10 kg (test)
    dist      torso mass, joint damping and contact friction each scaled by a factor drawn from
              the lower 80% of [0.7, 1.3] (train) or the upper 20% (test), at every reset

Physical parameters are changed on the MuJoCo model (`mjModel`) from values cached when the env
was built, so applying a variant twice never compounds. Variants that change the model act
before the task's own reset (so the initial state is computed under the new physics); those
that place goals act after it. docs/envs.md has the table with the paper row of each.
mujoco is imported only inside the functions that need it, after the GL backend is chosen.
"""

from __future__ import annotations

import fnmatch

import numpy as np

from dreamsac.errors import ConfigError

SPLITS = ("train", "test")
VIEW_ELEVATION = 15.0         # degrees above the horizontal (MuJoCo elevation -15)
VIEW_TEST_AZIMUTH = (0.0, 90.0)
PROBE_TEST_SCALE = (0.8, 1.2)
REACHER_RADIUS = 0.20         # DMC reacher's largest target radius (its targets: U[0.05, 0.20])
REACHER_MIN_RADIUS = 0.05     # DMC's own minimum, kept in both splits
FETCH_REACH_RADIUS = 0.15     # FetchReach target_range around the initial gripper position
HEAVY_MASS = {"train": 2.0, "test": 10.0}
DIST_RANGE = (0.7, 1.3)
DIST_TRAIN_FRACTION = 0.8


def _body_id(model, name: str) -> int:
    import mujoco

    return mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, name)


def _band(split: str, lo: float, hi: float, inner: float = 0.5, outer: float = 0.2):
    """train: [lo, lo + inner (hi - lo)], test: [hi - outer (hi - lo), hi]."""
    return (lo, lo + inner * (hi - lo)) if split == "train" else (hi - outer * (hi - lo), hi)


def dist_band(split: str) -> tuple[float, float]:
    lo, hi = DIST_RANGE
    cut = lo + DIST_TRAIN_FRACTION * (hi - lo)
    return (lo, cut) if split == "train" else (cut, hi)


class Variant:
    """One OOD axis. `envs` are fnmatch patterns of env names it is defined for."""

    name = ""
    envs: tuple[str, ...] = ()
    summary = ""
    paper = ""

    def supports(self, env_name: str) -> bool:
        """Whether the variant is defined for `env_name` (a probe's options after '?' ignored)."""
        base = env_name.partition("?")[0]
        return any(fnmatch.fnmatch(base, pat) for pat in self.envs)

    def build_kwargs(self, split: str) -> dict:
        """Extra constructor arguments of the base env (e.g. the number of objects)."""
        return {}

    def before_reset(self, env, split: str, rng: np.random.Generator) -> dict:
        return {}

    def after_reset(self, env, split: str, rng: np.random.Generator) -> dict:
        return {}


class Gravity(Variant):
    name, envs = "gravity", ("dmc:*", "fetch:*", "probe:pendulum")
    summary = "gravity vector x1.5 at test (train: default)"
    paper = "Table 2, Unseen Gravity"

    def before_reset(self, env, split, rng):
        k = 1.5 if split == "test" else 1.0
        if getattr(env, "is_probe", False):  # probe:pendulum
            env.g = env.default_g * k
            return {"gravity": np.array([0.0, 0.0, -env.g]), "gravity_scale": k}
        env.mj_model.opt.gravity[:] = env.model_defaults["opt.gravity"] * k
        return {"gravity": env.mj_model.opt.gravity.copy(), "gravity_scale": k}


class Friction(Variant):
    name, envs = "friction", ("dmc:*", "fetch:*")
    summary = "every geom's friction (sliding, torsional, rolling) x2.0 at test (train: default)"
    paper = "Table 2, Unseen Friction"

    def before_reset(self, env, split, rng):
        k = 2.0 if split == "test" else 1.0
        env.mj_model.geom_friction[:] = env.model_defaults["geom_friction"] * k
        return {"friction_scale": k}


class Dist(Variant):
    name, envs = "dist", ("dmc:walker_*", "dmc:cheetah_*")
    summary = ("torso mass (and inertia), joint damping, contact friction: three factors, each "
               f"~ U over the lower {DIST_TRAIN_FRACTION:.0%} of {list(DIST_RANGE)} (train) or the "
               "upper rest (test), resampled at every reset")
    paper = "Table 2, Unseen Dist."

    def before_reset(self, env, split, rng):
        model, d = env.mj_model, env.model_defaults
        lo, hi = dist_band(split)
        km, kd, kf = rng.uniform(lo, hi, 3)
        torso = _body_id(model, "torso")
        model.body_mass[:] = d["body_mass"]
        model.body_inertia[:] = d["body_inertia"]
        model.body_mass[torso] *= km
        model.body_inertia[torso] *= km
        model.dof_damping[:] = d["dof_damping"] * kd
        model.geom_friction[:] = d["geom_friction"] * kf
        return {"torso_mass_scale": float(km), "damping_scale": float(kd), "friction_scale": float(kf),
                "torso_mass": float(model.body_mass[torso])}


class Heavy(Variant):
    name, envs = "heavy", ("fetch:push", "fetch:slide")
    summary = "block mass 2 kg (train) or 10 kg (test), inertia scaled with it"
    paper = "Supp. D, Heavy Block (exploration baselines)"

    def before_reset(self, env, split, rng):
        model, d = env.mj_model, env.model_defaults
        body = _body_id(model, "object0")
        mass = HEAVY_MASS[split]
        model.body_mass[body] = mass
        model.body_inertia[body] = d["body_inertia"][body] * mass / d["body_mass"][body]
        return {"block_mass": float(model.body_mass[body])}


class Objects(Variant):
    name, envs = "objects", ("fetch:push",)
    summary = "1 block (train) or 3 blocks (test) on the table; the goal is for block 0"
    paper = "Table 2, Unseen Object"

    def build_kwargs(self, split):
        return {"n_objects": 3 if split == "test" else 1}

    def before_reset(self, env, split, rng):
        return {"objects": env.n_objects}


class View(Variant):
    name, envs = "view", ("dmc:*", "fetch:*", "probe:*")
    summary = (f"camera azimuth 0, elevation {VIEW_ELEVATION:g} deg (train); azimuth ~ "
               f"U{list(VIEW_TEST_AZIMUTH)} deg (test), resampled at every reset. Probe: 2-D "
               f"rotation ~ U{list(VIEW_TEST_AZIMUTH)} deg and scale ~ U{list(PROBE_TEST_SCALE)} (test)")
    paper = "Table 2, Unseen View; Fig. 3a"

    def before_reset(self, env, split, rng):
        az = 0.0 if split == "train" else float(rng.uniform(*VIEW_TEST_AZIMUTH))
        if getattr(env, "is_probe", False):
            scale = 1.0 if split == "train" else float(rng.uniform(*PROBE_TEST_SCALE))
            env.set_view(rotation=az, scale=scale)
            return {"camera_rotation": az, "camera_scale": scale}
        env.set_view(azimuth=az, elevation=VIEW_ELEVATION)
        return {"camera_azimuth": az, "camera_elevation": VIEW_ELEVATION}


class Goal(Variant):
    name, envs = "goal", ("dmc:reacher_*", "fetch:reach")
    summary = (f"target radius ~ U over the inner 50% (train) or outer 20% (test) of the workspace "
               f"radius: Reacher R = {REACHER_RADIUS} m (train r >= {REACHER_MIN_RADIUS}, DMC's minimum), "
               f"FetchReach R = {FETCH_REACH_RADIUS} m around the initial gripper, direction uniform")
    paper = "Table 2, Unseen Goal"

    def after_reset(self, env, split, rng):
        if getattr(env, "domain", None) == "reacher":
            lo, hi = _band(split, 0.0, REACHER_RADIUS)
            r = float(rng.uniform(max(lo, REACHER_MIN_RADIUS), hi))
            angle = rng.uniform(0, 2 * np.pi)
            env.set_goal(np.array([r * np.sin(angle), r * np.cos(angle)]))
            return {"goal_radius": r, "goal_radius_fraction": r / REACHER_RADIUS}
        lo, hi = _band(split, 0.0, FETCH_REACH_RADIUS)
        r = float(rng.uniform(lo, hi))
        u = rng.normal(size=3)
        offset = r * u / np.linalg.norm(u)
        env.set_goal(env.goal_center + offset)
        return {"goal_radius": r, "goal_radius_fraction": r / FETCH_REACH_RADIUS}


VARIANTS: dict[str, Variant] = {v.name: v for v in (View(), Goal(), Objects(), Gravity(), Friction(),
                                                    Heavy(), Dist())}


def variants_for(env_name: str) -> list[str]:
    """Names of the variants defined for `env_name`."""
    return [n for n, v in VARIANTS.items() if v.supports(env_name)]


def get_variant(env_name: str, variant: str, split: str) -> Variant:
    """The Variant object, or a ConfigError naming the valid choices."""
    if split not in SPLITS:
        raise ConfigError(f"unknown split {split!r}; valid splits: {', '.join(SPLITS)}")
    if variant not in VARIANTS:
        raise ConfigError(f"unknown variant {variant!r}; known variants: {', '.join(VARIANTS)}")
    v = VARIANTS[variant]
    if not v.supports(env_name):
        valid = variants_for(env_name)
        raise ConfigError(f"variant {variant!r} is not defined for {env_name}; defined for it: "
                         f"{', '.join(valid) if valid else 'none'} ({variant!r} applies to "
                         f"{', '.join(v.envs)})")
    return v


MODEL_FIELDS = ("opt.gravity", "geom_friction", "body_mass", "body_inertia", "dof_damping")


def cache_model_defaults(model) -> dict[str, np.ndarray]:
    """Copies of the model arrays variants scale, taken when the env is built."""
    out = {}
    for field in MODEL_FIELDS:
        obj = model
        for part in field.split("."):
            obj = getattr(obj, part)
        out[field] = np.array(obj, copy=True)
    return out


class VariantHost:
    """Mixed into the base envs: applies `self.variant` around the task's own reset."""

    variant: Variant | None = None
    split = "train"

    def _init_variant(self, variant: Variant | None, split: str, seed: int | None) -> None:
        self.variant, self.split = variant, split
        self._variant_rng = np.random.default_rng(None if seed is None else [seed, 0x5EED])
        if hasattr(self, "mj_model"):
            self.model_defaults = cache_model_defaults(self.mj_model)

    def _variant_before(self, seed: int | None) -> dict:
        if seed is not None:
            self._variant_rng = np.random.default_rng([seed, 0x5EED])
        if self.variant is None:
            return {}
        return self.variant.before_reset(self, self.split, self._variant_rng)

    def _variant_after(self, values: dict) -> dict:
        """The reset info: {"variant": {name, split, applied values...}} when a variant is set."""
        if self.variant is None:
            return {}
        values = {**values, **self.variant.after_reset(self, self.split, self._variant_rng)}
        return {"variant": {"name": self.variant.name, "split": self.split, **values}}
