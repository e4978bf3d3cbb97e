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


class _Raster:
    """Draws discs and line segments on a (size, size, 3) uint8 canvas; world units -> pixels
    through a similarity transform (rotation `angle`, `scale` pixels per unit, centred)."""

    def __init__(self, size: int, half_width: float):
        self.size = size
        self.half_width = half_width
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
        img[:] = (24, 28, 40)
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
    the read-out `body_colors` and `body_positions(q)` (world positions (K, 2) of those bodies)."""

    metadata = {"render_modes": ["rgb_array"]}
    render_mode = "rgb_array"
    is_probe = True
    dim = 1
    force_dim = 1
    half_width = 1.0          # world units from the image centre to its edge at scale 1

    def __init__(self, seed: int | None = 0, *, size: int = 64, repeat: int = 1, dt: float = 0.05,
                 substeps: int = 10, force_scale: float = 1.0, shadows: bool = True,
                 variant=None, split: str = "train"):
        del shadows  # no lights: accepted so that make_env's common keywords apply
        if repeat < 1:
            raise ConfigError(f"repeat must be >= 1, got {repeat}")
        self.repeat, self.dt, self.substeps, self.force_scale = repeat, dt, substeps, force_scale
        self.raster = _Raster(size, self.half_width)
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
        self.q, self.p = self.sample_state(self._rng)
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

    def energy(self, q, p):
        return p[0] ** 2 / (2 * self.m * self.l ** 2) + self.m * self.g * self.l * (1 - np.cos(q[0]))

    def dHdp(self, q, p):
        return p / (self.m * self.l ** 2)

    def dHdq(self, q, p):
        return np.array([self.m * self.g * self.l * np.sin(q[0])])

    def sample_state(self, rng):
        return rng.uniform(-np.pi, np.pi, 1), rng.uniform(-2.0, 2.0, 1)

    body_colors = ((230, 80, 60),)

    def body_positions(self, q):
        return (self.l * np.array([np.sin(q[0]), -np.cos(q[0])]))[None]

    def draw(self, q):
        img = self.raster.canvas()
        bob = self.l * np.array([np.sin(q[0]), -np.cos(q[0])])
        self.raster.segment(img, (0, 0), bob, 0.08, (200, 200, 200))
        self.raster.disc(img, (0, 0), 0.07, (120, 120, 120))
        self.raster.disc(img, bob, 0.2, (230, 80, 60))
        return img


class Spring(ProbeEnv):
    """A mass m on an isotropic 2-D spring of stiffness k anchored at the origin; the action is
    a force (2,) on the mass."""

    dim = force_dim = 2
    half_width = 1.6
    m, k = 1.0, 4.0

    def energy(self, q, p):
        return p @ p / (2 * self.m) + self.k * q @ q / 2

    def dHdp(self, q, p):
        return p / self.m

    def dHdq(self, q, p):
        return self.k * q

    def sample_state(self, rng):
        return rng.uniform(-0.8, 0.8, 2), rng.uniform(-1.0, 1.0, 2)

    body_colors = ((70, 170, 230),)

    def body_positions(self, q):
        return np.asarray(q, float)[None]

    def draw(self, q):
        img = self.raster.canvas()
        self.raster.segment(img, (0, 0), q, 0.05, (160, 160, 160))
        self.raster.disc(img, (0, 0), 0.06, (120, 120, 120))
        self.raster.disc(img, q, 0.18, (70, 170, 230))
        return img


class TwoBody(ProbeEnv):
    """Two masses in the plane under softened Newtonian attraction; q = (x1, y1, x2, y2). The
    action (4,) is a force on each body. States start near a circular orbit about the origin."""

    dim = force_dim = 4
    half_width = 2.0
    m1, m2, G, eps = 1.0, 1.0, 1.0, 0.1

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

    body_colors = ((240, 190, 60), (90, 200, 120))

    def body_positions(self, q):
        return np.stack(self._split(np.asarray(q, float)))

    def draw(self, q):
        img = self.raster.canvas()
        x1, x2 = self._split(q)
        self.raster.disc(img, x1, 0.2, (240, 190, 60))
        self.raster.disc(img, x2, 0.2, (90, 200, 120))
        return img


PROBE_CLASSES = {"pendulum": Pendulum, "spring": Spring, "two_body": TwoBody}
