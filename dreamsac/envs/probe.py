"""Known-energy physics probes: small frictionless systems rendered with numpy (no OpenGL).

    probe:pendulum   one rigid pendulum     q = theta (1,)         H = p^2 / (2 m l^2) + m g l (1 - cos q)
    probe:spring     a mass on a 2-D spring q = x (2,)             H = |p|^2 / 2m + k |q|^2 / 2
    probe:two_body   two masses, softened   q = (x1, x2) (4,)      H = sum |p_i|^2 / 2m_i - G m1 m2 / sqrt(r^2 + eps^2)
                     gravity

Each agent step integrates Hamilton's equations with `substeps` classical RK4 steps, the external
force F = force_scale * action entering as dp/dt = -dH/dq + F. The env carries the work done by
that force, W = int F . dq/dt dt, as an extra state integrated by the same RK4 steps, so the
energy balance E_t - E_0 = W_t holds to integrator precision (and E is constant for a = 0).

Info at reset and every step: `energy` (true H), `work` (cumulative W since reset) and `state`
(q and p concatenated, float64). The `view` variant rotates and scales the 2-D camera.

Options (constructor keywords, or after a `?` in the env name: `probe:spring?radius=0.6,bg=grey`,
parsed by `registry.parse_env_name`): `radius` (each body's radius in world units; the frame grows
to keep the bodies inside), `bg` (`dark`, the default; `grey`, the DM suite's; or a grey level in
[0, 1]) and `params` (`default`, or `dm`: the physical parameters, body sizes, frame and
initial-state distribution of DeepMind's Hamiltonian dynamics suite, on its grey). `settings()`
returns what an env resolved them to; docs/envs.md has the table.

Known-answer read-out (for evaluating predicted frames): `body_positions(q)` gives the true
world position of each coloured body, `locate(images)` reads them back from frames as the
centroid of the pixels of each body's colour (NaN where a body cannot be found, e.g. in a
blur, whose colours are mixed with the background).
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np

from dreamsac.errors import ConfigError

from .variants import VariantHost
from .wrappers import unit_action_space

PROBES = ("pendulum", "spring", "two_body")
OPTIONS = ("radius", "bg", "params")        # the options a probe's env name may carry after '?'
PARAMS = ("default", "dm")
# Background colours: our dark blue-grey (the default), and the DM suite's grey: its renderer's
# background_color (0.321, 0.349, 0.368), "not black as we have experienced issues when training
# models with black background" (dm_hamiltonian_dynamics_suite, hamiltonian_systems/utils.py).
BACKGROUNDS = {"dark": (24, 28, 40), "grey": (82, 89, 94)}
LOCATE_TOL = 40.0                           # `locate`'s colour tolerance: a background must be farther


def _number(key: str, value, lo: float = 0.0, hi: float = float("inf"), closed: bool = False) -> float:
    """A probe option's number, or one ConfigError line saying what it must be."""
    try:
        x = float(value)
    except (TypeError, ValueError):
        x = float("nan")
    if not (np.isfinite(x) and (lo <= x <= hi if closed else lo < x <= hi)):
        where = f"in [{lo:g}, {hi:g}]" if closed else f"> {lo:g}" + ("" if hi == float("inf") else f" and <= {hi:g}")
        raise ConfigError(f"probe option {key} must be a number {where}, got {value!r} "
                          f"(e.g. probe:spring?{key}={'0.5' if closed else '0.6'})")
    return x


def background_color(bg) -> tuple[int, int, int]:
    """RGB of a `bg` option: 'dark', 'grey' (or 'gray'), or a grey level in [0, 1]."""
    if isinstance(bg, str) and bg.lower() in (*BACKGROUNDS, "gray"):
        return BACKGROUNDS["grey" if bg.lower() == "gray" else bg.lower()]
    if isinstance(bg, str):
        try:
            float(bg)
        except ValueError:
            raise ConfigError(f"probe option bg must be dark, grey or a grey level in [0, 1], got {bg!r} "
                              f"(e.g. probe:pendulum?bg=grey)") from None
    level = round(255 * _number("bg", bg, 0.0, 1.0, closed=True))
    return (level, level, level)


def foreground_fraction(frames: np.ndarray, tol: float = 0.1, background: np.ndarray | None = None) -> float:
    """Mean fraction of a frame's pixels that differ from the static background by more than
    `tol` (max over RGB, in [0, 1]). frames (N, S, S, 3) uint8; `background` (S, S, 3) uint8,
    by default the per-pixel median of `frames`: the rule of `evaluation.metrics.background` /
    `foreground_mse`, in numpy (this package does not import torch). A probe's true background
    is `env.background_image()`; the median misses a body that covers a pixel in most frames."""
    frames = np.asarray(frames).reshape(-1, *np.shape(frames)[-3:])
    bg = (np.median(frames, 0) if background is None else np.asarray(background)).astype(np.float32) / 255.0
    return float((np.abs(frames / 255.0 - bg).max(-1) > tol).mean())


class _Raster:
    """Draws discs and line segments on a (size, size, 3) uint8 canvas; world units -> pixels
    through a similarity transform (rotation `angle`, `scale` pixels per unit, centred)."""

    def __init__(self, size: int, half_width: float, background=BACKGROUNDS["dark"]):
        self.size = size
        self.half_width = half_width
        self.background = tuple(background)
        c = (np.arange(size) + 0.5)
        self.px, self.py = np.meshgrid(c, c)                        # (S, S) pixel centres
        self.set_camera(0.0, 1.0)

    def set_camera(self, angle_deg: float, scale: float) -> None:
        a = np.deg2rad(angle_deg)
        self.rot = np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
        self.ppu = scale * self.size / (2 * self.half_width)        # pixels per world unit

    def to_px(self, xy: np.ndarray) -> np.ndarray:
        """World (..., 2), y up -> pixel (..., 2), y down."""
        p = (xy @ self.rot.T) * self.ppu
        return np.stack([self.size / 2 + p[..., 0], self.size / 2 - p[..., 1]], -1)

    def canvas(self) -> np.ndarray:
        img = np.empty((self.size, self.size, 3), np.uint8)
        img[:] = self.background
        return img

    def disc(self, img, xy, radius, color) -> None:
        cx, cy = self.to_px(np.asarray(xy, float))
        r = radius * self.ppu
        img[(self.px - cx) ** 2 + (self.py - cy) ** 2 <= r * r] = color

    def segment(self, img, a, b, width, color) -> None:
        (ax, ay), (bx, by) = self.to_px(np.asarray(a, float)), self.to_px(np.asarray(b, float))
        dx, dy = bx - ax, by - ay
        t = np.clip(((self.px - ax) * dx + (self.py - ay) * dy) / max(dx * dx + dy * dy, 1e-12), 0, 1)
        d2 = (self.px - ax - t * dx) ** 2 + (self.py - ay - t * dy) ** 2
        img[d2 <= (0.5 * width * self.ppu) ** 2] = color


class ProbeEnv(VariantHost, gym.Env):
    """Base class: subclasses define `dim` (of q), `force_dim`, `energy(q, p)`, `dHdq`, `dHdp`,
    `force_map` (action -> generalised force on q), `sample_state(rng)`, `draw(q)`, and for
    the read-out `body_colors` and `body_positions(q)` (world positions (K, 2) of those bodies).

    Body size and frame: `body_radius` (the default radius) and `reach` (the farthest a body's
    centre gets from the image centre under zero action, from the initial-state distribution);
    with a `radius` option the frame's half-width becomes max(`half_width`, reach + radius), so
    the default frames are unchanged and a large body is never cut by the edge. `params="dm"`
    takes `dm_params` (set on the instance), `dm_radius`, `dm_reach`, `dm_half_width` and
    `sample_dm_state` instead."""

    metadata = {"render_modes": ["rgb_array"]}
    render_mode = "rgb_array"
    is_probe = True
    dim = 1
    force_dim = 1
    half_width = 1.0          # world units from the image centre to its edge at scale 1
    body_radius = 0.2         # default radius of the bodies (world units)
    reach = 1.0               # farthest body centre from the image centre under zero action
    dm_params: dict = {}      # params="dm": attributes set on the instance
    dm_radius = dm_reach = dm_half_width = 1.0

    def __init__(self, seed: int | None = 0, *, size: int = 64, repeat: int = 1, dt: float = 0.05,
                 substeps: int = 10, force_scale: float = 1.0, shadows: bool = True,
                 variant=None, split: str = "train", radius=None, bg=None, params: str = "default"):
        del shadows  # no lights: accepted so that make_env's common keywords apply
        if repeat < 1:
            raise ConfigError(f"repeat must be >= 1, got {repeat}")
        if params not in PARAMS:
            raise ConfigError(f"probe option params must be one of {', '.join(PARAMS)}, got {params!r} "
                              f"(e.g. probe:pendulum?params=dm)")
        self.repeat, self.dt, self.substeps, self.force_scale = repeat, dt, substeps, force_scale
        self.params = params
        dm = params == "dm"
        if dm:
            for key, value in self.dm_params.items():
                setattr(self, key, value)
        base_radius, reach = (self.dm_radius, self.dm_reach) if dm else (self.body_radius, self.reach)
        self.radius = base_radius if radius is None else _number("radius", radius)
        self.half_width = max(self.dm_half_width if dm else type(self).half_width, reach + self.radius)
        self.background = background_color(bg if bg is not None else ("grey" if dm else "dark"))
        for color in self.body_colors:
            if np.abs(np.subtract(color, self.background)).max() <= LOCATE_TOL:
                raise ConfigError(f"probe option bg={bg} is within {LOCATE_TOL:g} of the body colour {color} "
                                  f"(the read-out could not tell them apart); choose another")
        self.raster = _Raster(size, self.half_width, self.background)
        self.action_space = unit_action_space(self.force_dim)
        self.observation_space = gym.spaces.Dict(
            {"image": gym.spaces.Box(0, 255, (size, size, 3), np.uint8)})
        self.default_time_limit = 250
        self._rng = np.random.default_rng(seed)
        self.q = np.zeros(self.dim)
        self.p = np.zeros(self.dim)
        self.work = 0.0
        self._image = None
        self._init_variant(variant, split, seed)

    # -------------------------------------------------------------- physics
    def gen_force(self, q: np.ndarray, action: np.ndarray) -> np.ndarray:
        """Generalised force on q (dim,) from a [-1, 1] action: F = force_scale * a by default."""
        return self.force_scale * action

    def _deriv(self, y: np.ndarray, action: np.ndarray) -> np.ndarray:
        """y = (q, p, W): dq/dt = dH/dp, dp/dt = -dH/dq + F, dW/dt = F . dq/dt."""
        q, p = y[:self.dim], y[self.dim:2 * self.dim]
        f = self.gen_force(q, action)
        qdot = self.dHdp(q, p)
        return np.concatenate([qdot, -self.dHdq(q, p) + f, [f @ qdot]])

    def _rk4(self, action: np.ndarray, h: float) -> None:
        y = np.concatenate([self.q, self.p, [self.work]])
        k1 = self._deriv(y, action)
        k2 = self._deriv(y + 0.5 * h * k1, action)
        k3 = self._deriv(y + 0.5 * h * k2, action)
        k4 = self._deriv(y + h * k3, action)
        y = y + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        self.q, self.p, self.work = y[:self.dim], y[self.dim:2 * self.dim], float(y[-1])

    # -------------------------------------------------------------- gym API
    def set_view(self, rotation: float = 0.0, scale: float = 1.0) -> None:
        """2-D camera: rotate the image by `rotation` degrees and zoom by `scale`."""
        self.raster.set_camera(rotation, scale)

    def render_from(self, azimuth: float, elevation: float = 0.0, scale: float = 1.0) -> np.ndarray:
        """The current state with the 2-D camera rotated by `azimuth` degrees (elevation is
        ignored: the probes are planar); the env's own view is restored."""
        saved = self.raster.rot, self.raster.ppu
        self.raster.set_camera(azimuth, scale)
        try:
            return self.draw(self.q)
        finally:
            self.raster.rot, self.raster.ppu = saved

    def reset(self, *, seed: int | None = None, options=None):
        super().reset(seed=seed)
        if seed is not None:
            self._rng = np.random.default_rng(seed)
        values = self._variant_before(seed)
        self.q, self.p = (self.sample_dm_state if self.params == "dm" else self.sample_state)(self._rng)
        self.work = 0.0
        return self._observe(), {**self._info(), **self._variant_after(values)}

    def step(self, action):
        action = np.clip(np.asarray(action, np.float64).reshape(self.force_dim), -1, 1)
        h = self.dt / self.substeps
        for _ in range(self.repeat * self.substeps):
            self._rk4(action, h)
        return self._observe(), 0.0, False, False, self._info()

    def render(self):
        return self._image

    def background_image(self) -> np.ndarray:
        """The frame without its moving parts: the background and the fixed anchor (uint8)."""
        img = self.raster.canvas()
        self.draw_anchor(img)
        return img

    def draw_anchor(self, img) -> None:
        """Draw the static parts (pivot, spring anchor) on `img`."""

    def settings(self) -> dict:
        """What the options resolved to: params, body radius, frame half-width, background RGB
        and the physical constants (JSON-serialisable; datasets record it)."""
        return {"params": self.params, "radius": float(self.radius), "half_width": float(self.half_width),
                "background": list(self.background), "dt": float(self.dt),
                **{k: float(getattr(self, k)) for k in self.constants}}

    constants: tuple = ()     # names of the physical constants (class attributes)

    # -------------------------------------------------------------- known-answer read-out
    body_colors: tuple = ()   # RGB of each body's disc, in the order of body_positions

    def locate(self, images: np.ndarray, tol: float = 40.0, min_pixels: int = 3) -> np.ndarray:
        """Body positions read from frames: images (..., S, S, 3) uint8 or float in [0, 1] ->
        world positions (..., K, 2), the centroid of the pixels within `tol` (max over RGB) of
        body k's colour, mapped back through this env's camera; NaN where fewer than
        `min_pixels` such pixels exist (the body is lost)."""
        images = np.asarray(images)
        if images.dtype != np.uint8:
            images = np.clip(images * 255.0, 0, 255)
        lead = images.shape[:-3]
        flat = images.reshape(-1, *images.shape[-3:]).astype(np.float32)
        out = np.full((flat.shape[0], len(self.body_colors), 2), np.nan)
        inv = np.linalg.inv(self.raster.rot)
        for k, color in enumerate(self.body_colors):
            mask = (np.abs(flat - np.asarray(color, np.float32)).max(-1) <= tol)      # (M, S, S)
            count = mask.sum((1, 2))
            ok = count >= min_pixels
            cx = (mask * self.raster.px).sum((1, 2)) / np.maximum(count, 1)
            cy = (mask * self.raster.py).sum((1, 2)) / np.maximum(count, 1)
            centre = self.raster.size / 2
            p = np.stack([cx - centre, centre - cy], -1) / self.raster.ppu             # (M, 2), rotated world
            world = p @ inv.T
            out[ok, k] = world[ok]
        return out.reshape(*lead, len(self.body_colors), 2)

    def _info(self) -> dict:
        return {"energy": float(self.energy(self.q, self.p)), "work": self.work,
                "state": np.concatenate([self.q, self.p])}

    def _observe(self) -> dict:
        self._image = self.draw(self.q)
        return {"image": self._image}


class Pendulum(ProbeEnv):
    """A point mass m on a massless rod of length l; q = angle from the downward vertical.
    The action is a torque tau = force_scale * a (N m)."""

    dim = force_dim = 1
    half_width = 1.4
    m, l, g = 1.0, 1.0, 9.81
    default_g = g
    constants = ("m", "l", "g")
    reach = 1.0                                   # = l
    # DM suite PENDULUM: m 0.5, g 3, l 1; the particle's radius sqrt(m / pi); canvas +-(l + radius)
    dm_params = {"m": 0.5, "l": 1.0, "g": 3.0, "default_g": 3.0}
    dm_radius = float(np.sqrt(0.5 / np.pi))
    dm_reach = 1.0
    dm_half_width = dm_reach + dm_radius

    def energy(self, q, p):
        return p[0] ** 2 / (2 * self.m * self.l ** 2) + self.m * self.g * self.l * (1 - np.cos(q[0]))

    def dHdp(self, q, p):
        return p / (self.m * self.l ** 2)

    def dHdq(self, q, p):
        return np.array([self.m * self.g * self.l * np.sin(q[0])])

    def sample_state(self, rng):
        return rng.uniform(-np.pi, np.pi, 1), rng.uniform(-2.0, 2.0, 1)

    def sample_dm_state(self, rng):
        """The DM suite's: (q, p) on a circle of radius ~ U[1.3, 2.3], direction uniform."""
        r, a = rng.uniform(1.3, 2.3), rng.uniform(0, 2 * np.pi)
        return np.array([r * np.cos(a)]), np.array([r * np.sin(a)])

    body_colors = ((230, 80, 60),)

    def body_positions(self, q):
        return (self.l * np.array([np.sin(q[0]), -np.cos(q[0])]))[None]

    def draw(self, q):
        img = self.raster.canvas()
        bob = self.l * np.array([np.sin(q[0]), -np.cos(q[0])])
        self.raster.segment(img, (0, 0), bob, 0.08, (200, 200, 200))
        self.draw_anchor(img)
        self.raster.disc(img, bob, self.radius, (230, 80, 60))
        return img

    def draw_anchor(self, img) -> None:
        self.raster.disc(img, (0, 0), 0.07, (120, 120, 120))


class Spring(ProbeEnv):
    """A mass m on an isotropic 2-D spring of stiffness k anchored at the origin; the action is
    a force (2,) on the mass."""

    dim = force_dim = 2
    half_width = 1.6
    m, k = 1.0, 4.0
    constants = ("m", "k")
    body_radius = 0.18
    # each axis oscillates with amplitude sqrt(q_i^2 + p_i^2 / (k m)) <= sqrt(0.8^2 + 1^2 / 4)
    reach = float(np.sqrt(2 * (0.8 ** 2 + 1.0 / 4.0)))
    # DM suite MASS_SPRING: m 0.5, k 2; radius sqrt(m / pi); amplitude <= 1; canvas +-(1 + radius)
    dm_params = {"m": 0.5, "k": 2.0}
    dm_radius = float(np.sqrt(0.5 / np.pi))
    dm_reach = 1.0
    dm_half_width = dm_reach + dm_radius

    def energy(self, q, p):
        return p @ p / (2 * self.m) + self.k * q @ q / 2

    def dHdp(self, q, p):
        return p / self.m

    def dHdq(self, q, p):
        return self.k * q

    def sample_state(self, rng):
        return rng.uniform(-0.8, 0.8, 2), rng.uniform(-1.0, 1.0, 2)

    def sample_dm_state(self, rng):
        """The DM suite's annulus in 2-D: (q, p / sqrt(k m)) in R^4 of norm ~ U[0.1, 1.0],
        direction uniform; so the amplitude (<= 1) and the energy k A^2 / 2 range as theirs."""
        u = rng.normal(size=4)
        y = rng.uniform(0.1, 1.0) * u / np.linalg.norm(u)
        return y[:2], y[2:] * np.sqrt(self.k * self.m)

    body_colors = ((70, 170, 230),)

    def body_positions(self, q):
        return np.asarray(q, float)[None]

    def draw(self, q):
        img = self.raster.canvas()
        self.raster.segment(img, (0, 0), q, 0.05, (160, 160, 160))
        self.draw_anchor(img)
        self.raster.disc(img, q, self.radius, (70, 170, 230))
        return img

    def draw_anchor(self, img) -> None:
        self.raster.disc(img, (0, 0), 0.06, (120, 120, 120))


class TwoBody(ProbeEnv):
    """Two masses in the plane under softened Newtonian attraction; q = (x1, y1, x2, y2). The
    action (4,) is a force on each body. States start near a circular orbit about the origin."""

    dim = force_dim = 4
    half_width = 2.0
    m1, m2, G, eps = 1.0, 1.0, 1.0, 0.1
    constants = ("m1", "m2", "G", "eps")
    # apoapsis of the fastest start (1.1 x circular speed at r = 1): r (f^2 / (2 - f^2)) = 1.53
    reach = 1.55
    # DM suite TWO_BODY: m 1, g 1; radius sqrt(m / pi); canvas +-2.75 (bodies start within 1.5 sqrt 2)
    dm_params = {"m1": 1.0, "m2": 1.0, "G": 1.0}
    dm_radius = float(np.sqrt(1.0 / np.pi))
    dm_reach = float(1.5 * np.sqrt(2))
    dm_half_width = 2.75

    def _split(self, x):
        return x[:2], x[2:]

    def energy(self, q, p):
        (x1, x2), (p1, p2) = self._split(q), self._split(p)
        r2 = (x1 - x2) @ (x1 - x2)
        return p1 @ p1 / (2 * self.m1) + p2 @ p2 / (2 * self.m2) - self.G * self.m1 * self.m2 / np.sqrt(r2 + self.eps ** 2)

    def dHdp(self, q, p):
        return np.concatenate([p[:2] / self.m1, p[2:] / self.m2])

    def dHdq(self, q, p):
        d = q[:2] - q[2:]
        g = self.G * self.m1 * self.m2 * d / (d @ d + self.eps ** 2) ** 1.5
        return np.concatenate([g, -g])

    def sample_state(self, rng):
        r = rng.uniform(0.5, 1.0)                                   # distance of each body from the origin
        a = rng.uniform(0, 2 * np.pi)
        x1 = r * np.array([np.cos(a), np.sin(a)])
        # circular speed for separation 2r (equal masses): v^2 = G m / (4 r), times a random factor
        v = np.sqrt(self.G * self.m2 / (4 * r)) * rng.uniform(0.8, 1.1)
        v1 = v * np.array([-np.sin(a), np.cos(a)])
        return np.concatenate([x1, -x1]), np.concatenate([self.m1 * v1, -self.m2 * v1])

    def sample_dm_state(self, rng):
        """The DM suite's: body 1 at x ~ U[0.5, 1.5]^2, body 2 at -x, each at the circular speed
        1 / (2 sqrt r) of unsoftened gravity (G = m = 1), clockwise."""
        x1 = rng.uniform(0.5, 1.5, 2)
        r = np.linalg.norm(x1)
        v1 = np.array([x1[1], -x1[0]]) / (2 * r ** 1.5)
        return np.concatenate([x1, -x1]), np.concatenate([self.m1 * v1, -self.m2 * v1])

    body_colors = ((240, 190, 60), (90, 200, 120))

    def body_positions(self, q):
        return np.stack(self._split(np.asarray(q, float)))

    def draw(self, q):
        img = self.raster.canvas()
        x1, x2 = self._split(q)
        self.raster.disc(img, x1, self.radius, (240, 190, 60))
        self.raster.disc(img, x2, self.radius, (90, 200, 120))
        return img


PROBE_CLASSES = {"pendulum": Pendulum, "spring": Spring, "two_body": TwoBody}
