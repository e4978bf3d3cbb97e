"""Building blocks shared by every model: symlog, twohot regression, the tanh-Gaussian, MLP,
CNN encoder/decoder.

Symbols (docs/symbols.md): B batch, T time, K latents (`stoch`), C classes, A action size,
E embedding size, F feature size (deter + K*C).
"""

from __future__ import annotations

import math

import torch
from torch import nn

from dreamsac.errors import ConfigError


# ----------------------------------------------------------------------------- transforms
def symlog(x: torch.Tensor) -> torch.Tensor:
    """symlog(x) = sign(x) ln(|x| + 1)   (DreamerV3, Eq. 9)."""
    return torch.sign(x) * torch.log1p(torch.abs(x))


def symexp(x: torch.Tensor) -> torch.Tensor:
    """symexp(x) = sign(x) (exp(|x|) - 1), the inverse of symlog."""
    return torch.sign(x) * torch.expm1(torch.abs(x))


class TwoHot:
    """Discrete regression over `bins` equally spaced in symlog space (DreamerV3, Eq. 10-11).

    A target y is encoded as weights on the two bins that bracket symlog(y); the prediction is
    symexp of the expected bin under softmax(logits). Loss: cross-entropy to the twohot target.
    """

    def __init__(self, logits: torch.Tensor, low: float = -20.0, high: float = 20.0):
        self.logits = logits  # (..., bins)
        self.bins = torch.linspace(low, high, logits.shape[-1], device=logits.device)

    @staticmethod
    def encode(y: torch.Tensor, bins: torch.Tensor) -> torch.Tensor:
        """(...,) targets -> (..., bins) twohot weights of symlog(y)."""
        x = symlog(y).clamp(bins[0], bins[-1])
        hi = torch.searchsorted(bins, x.detach().contiguous(), right=False).clamp(1, len(bins) - 1)
        lo = hi - 1
        w_hi = (x - bins[lo]) / (bins[hi] - bins[lo])
        target = torch.zeros(*x.shape, len(bins), device=x.device, dtype=x.dtype)
        target.scatter_(-1, lo.unsqueeze(-1), (1 - w_hi).unsqueeze(-1))
        target.scatter_add_(-1, hi.unsqueeze(-1), w_hi.unsqueeze(-1))
        return target

    def mean(self) -> torch.Tensor:  # (...,)
        probs = torch.softmax(self.logits.float(), -1)
        return symexp((probs * self.bins).sum(-1))

    def log_prob(self, y: torch.Tensor) -> torch.Tensor:  # (...,)
        target = self.encode(y.float(), self.bins)
        return (target * torch.log_softmax(self.logits.float(), -1)).sum(-1)


class TanhNormal(torch.distributions.TransformedDistribution):
    """a = tanh(u), u ~ Normal(mean, std) in each action dimension: a Gaussian squashed into
    (-1, 1), the DreamSAC paper's tanh-Gaussian actor (Supp. C.2; Dreamer v1/v2's `tanh_normal`).
    mean, std (..., A); batch shape (...), event shape (A,).

    - `mode`: the greedy action tanh(mean), each dimension's median (tanh is monotone); the
      density's own mode is shifted off it by the Jacobian of tanh.
    - `log_prob(a)` clamps a strictly inside (-1, 1) first: a stored action (REINFORCE) may have
      been rounded to +-1 by tanh in float32, where atanh is infinite. The last `sample` or
      `rsample` itself is scored unclamped: the transform's cache (cache_size=1) returns its u.
    - `entropy()` has no closed form; it is the one-sample estimate -log p(a) at a reparameterised
      a = tanh(u), u ~ Normal(mean, std), as in Dreamer v1/v2: unbiased for the squashed policy's
      entropy and differentiable. The base Gaussian's entropy would not see the squashing: it is
      as high for a policy stuck at +-1 (u deep in tanh's flat tails) as for one centred on 0.
      Computed from u (no atanh)."""

    def __init__(self, mean: torch.Tensor, std: torch.Tensor):
        # validate_args=False: a non-finite mean must reach the loss (and the non-finite guard)
        base = torch.distributions.Independent(torch.distributions.Normal(mean, std, validate_args=False), 1,
                                               validate_args=False)
        super().__init__(base, torch.distributions.TanhTransform(cache_size=1), validate_args=False)
        self._last = None  # the last sample drawn, which the transform's cache can invert exactly

    @property
    def mode(self) -> torch.Tensor:  # (..., A)
        return torch.tanh(self.base_dist.mean)

    def sample(self, sample_shape=torch.Size()) -> torch.Tensor:
        self._last = super().sample(sample_shape)
        return self._last

    def rsample(self, sample_shape=torch.Size()) -> torch.Tensor:
        self._last = super().rsample(sample_shape)
        return self._last

    def log_prob(self, value: torch.Tensor) -> torch.Tensor:  # (..., A) -> (...)
        if value is not self._last:
            eps = torch.finfo(value.dtype).eps
            value = value.clamp(-1 + eps, 1 - eps)
        return super().log_prob(value)

    def entropy(self) -> torch.Tensor:  # (...,)
        u = self.base_dist.rsample()                                              # (..., A)
        log_det = 2 * (math.log(2) - u - nn.functional.softplus(-2 * u))          # log tanh'(u)
        return -(self.base_dist.log_prob(u) - log_det.sum(-1))


def to_autocast_dtype(x: torch.Tensor) -> torch.Tensor:
    """x in autocast's dtype while autocast is on for its device, else x unchanged. For a
    tensor several ops would each cast again (autocast caches casts of parameters only)."""
    device = x.device.type
    return x.to(torch.get_autocast_dtype(device)) if torch.is_autocast_enabled(device) else x


# ----------------------------------------------------------------------------- layers
class ChannelNorm(nn.LayerNorm):
    """LayerNorm over the channel axis of a (B, C, H, W) tensor."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return super().forward(x.permute(0, 2, 3, 1)).permute(0, 3, 1, 2)


class _SiLUDerivative(torch.autograd.Function):
    """g * silu'(x) as one autograd node, with its own analytic derivative (silu'')."""

    @staticmethod
    def forward(ctx, x: torch.Tensor, g: torch.Tensor) -> torch.Tensor:
        ctx.save_for_backward(x, g)
        return torch.ops.aten.silu_backward(g, x)

    @staticmethod
    def backward(ctx, gg: torch.Tensor):
        x, g = ctx.saved_tensors
        s = torch.sigmoid(x)
        d1 = s * (1 + x * (1 - s))                   # silu'(x)
        d2 = s * (1 - s) * (2 + x * (1 - 2 * s))     # silu''(x)
        return gg * g * d2, gg * d1


class _SiLU(torch.autograd.Function):
    @staticmethod
    def forward(ctx, x: torch.Tensor) -> torch.Tensor:
        ctx.save_for_backward(x)
        return nn.functional.silu(x)

    @staticmethod
    def backward(ctx, g: torch.Tensor) -> torch.Tensor:
        (x,) = ctx.saved_tensors
        return _SiLUDerivative.apply(x, g)


class SecondOrderSiLU(nn.Module):
    """SiLU(x) = x sigmoid(x), for networks that are differentiated twice (H_phi: the
    dynamics use dH/dq and dH/dp, and training differentiates through them again).

    The same function and derivatives as nn.SiLU, but under create_graph torch writes
    silu'(x) = s (1 + x (1 - s)) as a sigmoid and five elementwise products, each a node that
    saves a tensor of the layer's size; here the derivative is one node that saves (x, g) and
    knows its own derivative silu''(x) = s (1 - s) (2 + x (1 - 2 s)) (docs/performance.md).
    Higher orders still work, through ordinary ops."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return _SiLU.apply(x)


# activations by config name (behavior.act; the world model's heads use SiLU, DreamerV3's)
ACTIVATIONS: dict[str, type[nn.Module]] = {"silu": nn.SiLU, "elu": nn.ELU}


def activation(name: str) -> type[nn.Module]:
    """A name of ACTIVATIONS -> its module class."""
    if name not in ACTIVATIONS:
        raise ConfigError(f"unknown behavior.act '{name}'; valid: {list(ACTIVATIONS)}")
    return ACTIVATIONS[name]


def mlp(inp: int, units: int, layers: int, out: int | None = None, norm: bool = True,
        act: type[nn.Module] = nn.SiLU) -> nn.Sequential:
    """`layers` x (Linear -> LayerNorm -> act), then an optional Linear to `out`.

    norm=False: `layers` x (Linear with bias -> act), as in the Hamiltonian and the input
    matrix, whose second derivatives a LayerNorm would only complicate."""
    mods: list[nn.Module] = []
    for i in range(layers):
        linear = nn.Linear(inp if i == 0 else units, units, bias=not norm)
        mods += [linear, nn.LayerNorm(units), act()] if norm else [linear, act()]
    if out is not None:
        mods.append(nn.Linear(units if layers else inp, out))
    return nn.Sequential(*mods)


def zero_init_last(module: nn.Module) -> nn.Module:
    """Zero the output layer (DreamerV3 does this for the reward head and the critic)."""
    last = [m for m in module.modules() if isinstance(m, nn.Linear)][-1]
    nn.init.zeros_(last.weight)
    if last.bias is not None:
        nn.init.zeros_(last.bias)
    return module


class ConvEncoder(nn.Module):
    """64x64 image -> flat embedding: stride-2 4x4 convs, channels depth x (1, 2, 4, 8), to 4x4."""

    def __init__(self, depth: int, size: int = 64, channels: int = 3):
        super().__init__()
        stages = int(math.log2(size // 4))
        layers: list[nn.Module] = []
        inp = channels
        for i in range(stages):
            out = depth * 2**i
            layers += [nn.Conv2d(inp, out, 4, 2, 1, bias=False), ChannelNorm(out), nn.SiLU()]
            inp = out
        self.net = nn.Sequential(*layers)
        self.out_dim = inp * 4 * 4

    def forward(self, image: torch.Tensor) -> torch.Tensor:
        """(..., H, W, 3) uint8 -> (..., E)."""
        lead = image.shape[:-3]
        x = image.reshape(-1, *image.shape[-3:]).permute(0, 3, 1, 2).float() / 255.0 - 0.5
        return self.net(x).reshape(*lead, self.out_dim)


class ConvDecoder(nn.Module):
    """Features -> image mean in [0, 1] space: Linear to 4x4, stride-2 transposed convs to 64x64.

    act="silu": LayerNorm + SiLU between layers (DreamerV3); act="elu": ELU only (DreamSAC, Supp. C.2).
    """

    def __init__(self, feat: int, depth: int, size: int = 64, channels: int = 3, act: str = "silu"):
        super().__init__()
        stages = int(math.log2(size // 4))
        self.start = depth * 2 ** (stages - 1)
        self.proj = nn.Linear(feat, self.start * 16)
        layers: list[nn.Module] = []
        inp = self.start
        for i in reversed(range(stages)):
            last = i == 0
            out = channels if last else depth * 2 ** (i - 1)
            layers.append(nn.ConvTranspose2d(inp, out, 4, 2, 1, bias=last))
            if not last:
                layers += [ChannelNorm(out), nn.SiLU()] if act == "silu" else [nn.ELU()]
            inp = out
        self.net = nn.Sequential(*layers)
        self.channels_last = act == "elu"

    def forward(self, feat: torch.Tensor) -> torch.Tensor:
        """(..., F) -> (..., H, W, 3) float, target is image/255."""
        lead = feat.shape[:-1]
        x = self.proj(feat.reshape(-1, feat.shape[-1])).reshape(-1, self.start, 4, 4)
        if self.channels_last:
            # the ELU decoder's convs then run in oneDNN's preferred layout and the final permute
            # to (..., H, W, 3) is free (0.67x decoder time on CPU, docs/performance.md); the
            # ChannelNorm decoder turns channels-last after its first norm anyway (1.04x: not used)
            x = x.contiguous(memory_format=torch.channels_last)
        x = self.net(x) + 0.5                                                  # (M, 3, H, W)
        return x.permute(0, 2, 3, 1).reshape(*lead, *x.shape[2:], x.shape[1])
