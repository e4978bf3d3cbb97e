"""The DreamerV3 world model: encoder -> RSSM -> decoder, reward and continue heads, one loss.

Observations are a dict of `image` (B, T, H, W, 3) uint8 and optional vectors (B, T, n) (the
Fetch goal); vectors are symlog-squashed in and reconstructed in symlog space (DreamerV3).
"""

from __future__ import annotations

import torch
from torch import nn

from dreamsac.contrastive import SlotProjection, ViewAugment, info_nce
from dreamsac.errors import ConfigError
from dreamsac.nets import ConvDecoder, ConvEncoder, TwoHot, mlp, symlog, zero_init_last
from dreamsac.world_model.hssm import HamiltonianSSM
from dreamsac.world_model.rssm import RSSM
from dreamsac.world_model.slots import CNNSlotEncoder, SAViEncoder
from dreamsac.world_model.ssm import GROUPS, State

METHODS = ("dreamerv3", "dreamsac")
# the `dreamsac` settings that HamiltonianSSM takes (the others are the encoder's and L_vr's)
HSSM_KEYS = ("slots", "coord_dim", "hamiltonian", "separable", "h_layers", "h_heads", "h_width", "g_hidden",
             "dt", "train_integrator", "imag_integrator", "imag_second_order", "prior_init_std", "prior_min_std")


class WorldModel(nn.Module):
    """`method` picks encoder and dynamics; decoder, heads and the loss are shared.

    dreamerv3: CNN encoder -> categorical RSSM.
    dreamsac:  SAVi (or CNN, `dreamsac.encoder: cnn`) slots -> Hamiltonian state-space model.

    ssm_class, ssm_kwargs: the dreamsac dynamics' class (HamiltonianSSM or a subclass) and any
    keywords beyond the `dreamsac` config's; losses: extra loss terms, `term(wm, post, batch)`
    with a `scale`. Research variants come in through these (dreamsac/research/, which builds
    the world model with them); this module knows none of them.
    """

    def __init__(self, obs_space: dict[str, tuple], action_dim: int, cfg, *,
                 ssm_class: type = HamiltonianSSM, ssm_kwargs: dict | None = None, losses: tuple = ()):
        super().__init__()
        if cfg.method not in METHODS:
            raise ConfigError(f"unknown method '{cfg.method}'; valid methods: {list(METHODS)}")
        m = cfg.model
        self.cfg, self.method, self.action_dim = m, cfg.method, action_dim
        self.vr_head = None          # L_vr's projection head (dreamsac with loss_scales.vr > 0)
        self.extra_losses = tuple(losses)
        # reward-free pretraining (paper §3.3): no task reward reaches any parameter, so the
        # reward head is not trained (its loss is still logged); `explore.train_task_actor`
        # asks for the task reward and so keeps it
        self.reward_free = cfg.explore.kind != "none" and not cfg.explore.train_task_actor
        self.vector_keys = sorted(k for k, shape in obs_space.items() if k != "image")
        vec_dim = sum(obs_space[k][0] for k in self.vector_keys)
        size = obs_space["image"][0]
        if cfg.method == "dreamerv3":
            self.encoder = ConvEncoder(m.depth, size)
            embed = self.encoder.out_dim
            if vec_dim:
                self.vector_encoder = mlp(vec_dim, m.units, max(m.layers, 1))
                embed += m.units
            self.dynamics = RSSM(embed, action_dim, m.deter, m.hidden, m.stoch, m.classes, m.unimix)
            act = "silu"
        else:
            d = cfg.dreamsac
            zdim = 2 * d.coord_dim
            if d.encoder == "savi":
                self.encoder = SAViEncoder(d.slots, zdim, d.slot_dim, m.deter, d.slot_iters,
                                           d.backbone_width, vec_dim, d.post_min_std, size,
                                           d.checkpoint_backbone)
            elif d.encoder == "cnn":
                self.encoder = CNNSlotEncoder(d.slots, zdim, m.deter, m.depth, m.units, vec_dim,
                                              d.post_min_std, size)
            else:
                raise ConfigError(f"unknown dreamsac.encoder '{d.encoder}'; valid: ['cnn', 'savi']")
            self.dynamics = ssm_class(self.encoder.posterior, action_dim, m.deter, m.hidden, m.units,
                                      **{k: d[k] for k in HSSM_KEYS}, **(ssm_kwargs or {}))
            act = "elu"
            if m.loss_scales.vr > 0:  # L_vr (gamma = 0 is the "w/o L_vr" ablation)
                self.augment = ViewAugment(size)
                self.vr_head = SlotProjection(zdim, d.vr_dim)
                self.vr_frames, self.vr_temperature = d.vr_frames, d.vr_temperature
        feat = self.dynamics.feat_dim
        self.decoder = ConvDecoder(self.decoder_input_dim(), m.depth, size, act=act)
        if vec_dim:
            self.vector_decoder = mlp(feat, m.units, m.layers, vec_dim)
        self.reward_head = zero_init_last(mlp(feat, m.units, m.layers, m.bins))
        self.cont_head = mlp(feat, m.units, m.layers, 1)
        for term in self.extra_losses:
            term.check(self)

    def param_groups(self) -> dict[str, tuple[str, ...]]:
        """Adaptation group (ssm.GROUPS) -> prefixes of this module's parameter names: the
        dynamics' own groups (`StateSpaceModel.param_groups`) under "dynamics.", plus the
        encoder, decoder and heads."""
        own = {"encoder": ("encoder.", "vector_encoder.", "vr_head."), "decoder": ("decoder.", "vector_decoder."),
               "cont": ("cont_head.",), "reward": ("reward_head.",)}
        dyn = self.dynamics.param_groups()
        return {g: own.get(g, ()) + tuple(f"dynamics.{p}" for p in dyn.get(g, ())) for g in GROUPS}

    def neutral_extensions(self) -> tuple[str, ...]:
        """The dynamics' parameters that start where they change nothing
        (`StateSpaceModel.neutral_extensions`), as prefixes of this module's parameter names."""
        return tuple(f"dynamics.{p}" for p in self.dynamics.neutral_extensions())

    # ------------------------------------------------------------------ pieces
    def embed(self, obs: dict[str, torch.Tensor]) -> torch.Tensor:
        """(B, T, ...) observations -> (B, T, E) (dreamerv3) or (B, T, L, D) tokens (dreamsac)."""
        if self.method == "dreamsac":
            vec = symlog(self._vector(obs)) if self.vector_keys else None
            return self.encoder.embed(obs["image"], vec)
        parts = [self.encoder(obs["image"])]
        if self.vector_keys:
            parts.append(self.vector_encoder(symlog(self._vector(obs))))
        return torch.cat(parts, -1)

    def _vector(self, obs: dict[str, torch.Tensor]) -> torch.Tensor:
        return torch.cat([obs[k].float() for k in self.vector_keys], -1)

    def decoder_input_dim(self) -> int:
        """The size of what the image decoder reads: feat = (h, latent)."""
        return self.dynamics.feat_dim

    def decode(self, state: State) -> torch.Tensor:
        """Mean of p(x_t | s_t): states (B, [T,] ...) -> images (B, [T,] H, W, 3) in [0, 1]; the
        decoder reads feat = (h, latent)."""
        return self.decoder(self.dynamics.feat(state))

    def reward(self, feat: torch.Tensor) -> TwoHot:
        return TwoHot(self.reward_head(feat))

    def cont_logits(self, feat: torch.Tensor) -> torch.Tensor:
        return self.cont_head(feat).squeeze(-1)

    # ------------------------------------------------------------------ loss
    def loss(self, batch: dict[str, torch.Tensor]) -> tuple[torch.Tensor, State, dict]:
        """World-model loss of DreamerV3 (Eq. 5): L = L_pred + 0.5 L_dyn + 0.1 L_rep.

        batch: image (B, T, H, W, 3) uint8, action (B, T, A) = a_{t-1}, reward (B, T) = r_t,
        is_first (B, T), is_terminal (B, T), and any vector observation (B, T, n).
        Returns the scalar loss, the posterior states (B, T, ...) and metrics.
        """
        scales = self.cfg.loss_scales
        losses, post, prior, dyn = self.loss_terms(batch)
        scales = {**scales, **{t.variant_name: t.scale for t in self.extra_losses}}
        total = sum(scales[k] * v.mean() for k, v in losses.items() if not (k == "reward" and self.reward_free))
        metrics = {f"wm/{k}_loss": v.mean().detach() for k, v in losses.items()}
        metrics.update({"wm/kl": dyn.mean().detach(), "wm/loss": total.detach(),
                        "wm/prior_entropy": self.dynamics.entropy(prior).detach(),
                        "wm/post_entropy": self.dynamics.entropy(post).detach()})
        return total, post, metrics

    def prediction_losses(self, states: State, batch: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        """L_pred of states (B, T, ...) against the batch's frames (B, T, ...) they are of:
        -log p(x_t | s_t) - log p(r_t | s_t) - log p(c_t | s_t) (and the vector observation),
        each (B, T), the image summed over pixels. Reward-free pretraining computes the reward
        term without gradient."""
        B, T = batch["action"].shape[:2]
        feat = self.dynamics.feat(states)                                  # (B, T, F)
        assert feat.shape == (B, T, self.dynamics.feat_dim), feat.shape
        target = batch["image"].float() / 255.0
        image_loss = ((self.decode(states) - target) ** 2).sum((-3, -2, -1))  # (B, T)
        with torch.set_grad_enabled(torch.is_grad_enabled() and not self.reward_free):
            reward_loss = -self.reward(feat).log_prob(batch["reward"])         # (B, T)
        cont = 1.0 - batch["is_terminal"].float()
        cont_loss = nn.functional.binary_cross_entropy_with_logits(
            self.cont_logits(feat).float(), cont, reduction="none")           # (B, T)
        losses = {"image": image_loss, "reward": reward_loss, "cont": cont_loss}
        if self.vector_keys:
            vec = self.vector_decoder(feat).float()
            losses["vector"] = ((vec - symlog(self._vector(batch))) ** 2).sum(-1)
        return losses

    def state_frames(self, T: int) -> slice:
        """The frames of a (B, T) batch that `loss`'s states (B, T', ...) are of: all T here."""
        return slice(0, T)

    def loss_terms(self, batch: dict[str, torch.Tensor]) -> tuple[dict[str, torch.Tensor], State, State, torch.Tensor]:
        """The unscaled terms of `loss`, each (B, T) but vr and the extra terms (scalars), the
        posterior and prior states, and the KL before its free bits (B, T)."""
        m = self.cfg
        B, T = batch["action"].shape[:2]
        assert batch["action"].shape == (B, T, self.action_dim), batch["action"].shape
        for key in ("image", "reward", "is_first", "is_terminal", *self.vector_keys):
            assert batch[key].shape[:2] == (B, T), f"batch[{key!r}] is {tuple(batch[key].shape)}, not (B, T) = {(B, T)}"
        embed = self.embed(batch)                                      # (B, T, E)
        post, prior = self.dynamics.observe(embed, batch["action"], batch["is_first"])
        prior = self.dynamics.kl_prior(post, prior, batch["action"], batch["is_first"])
        losses = self.prediction_losses(post, batch)

        if self.vr_head is not None:
            losses["vr"] = self.view_loss(batch)
        for term in self.extra_losses:
            losses[term.variant_name] = term(self, post, batch)

        # L_dyn = max(1, KL[sg(q) || p]),  L_rep = max(1, KL[q || sg(p)])   (free bits)
        dyn = self.dynamics.kl(_sg(post), prior)
        rep = self.dynamics.kl(post, _sg(prior))
        losses["dyn"] = dyn.clamp(min=m.kl_free)
        losses["rep"] = rep.clamp(min=m.kl_free)

        scalars = ("vr", *(t.variant_name for t in self.extra_losses))
        assert all(v.shape == (B, T) for k, v in losses.items() if k not in scalars), \
            {k: tuple(v.shape) for k, v in losses.items()}
        return losses, post, prior, dyn

    def view_loss(self, batch: dict[str, torch.Tensor]) -> torch.Tensor:
        """L_vr (paper Eq. 4, Supp. B.3): InfoNCE between two augmented views of K replay frames.

        Each view is encoded as a *first frame*: slot attention starts from the prior of the
        learned initial state (`view_seed`), the same for every frame, with no goal vector. So
        the two views of a frame share nothing but their pixels, and L_vr can only be lowered
        by slots that recognise the same scene under both augmentations (docs/dreamsac.md).
        Seeding from the frame's own prior mean and h_t, as the sequence pass does, would let
        the shared seed alone identify the positive pair.
        """
        B, T = batch["image"].shape[:2]
        K = min(self.vr_frames, B * T)
        idx = torch.randperm(B * T, device=batch["image"].device)[:K]
        frames = batch["image"].reshape(B * T, *batch["image"].shape[2:])[idx]       # (K, H, W, 3)
        x = frames.permute(0, 3, 1, 2).float() / 255.0                              # (K, 3, H, W)
        views = torch.cat([self.augment(x), self.augment(x)]).permute(0, 2, 3, 1) * 255.0  # (2K, H, W, 3)
        vec = None
        if self.vector_keys:  # a goal vector would be shared by both views: give a constant one
            n = sum(batch[k].shape[-1] for k in self.vector_keys)
            vec = torch.zeros(2 * K, n, device=views.device)
        embed = self.encoder.embed(views, vec)                                        # (2K, ...)
        mean, deter = self.view_seed(2 * K)                                           # (2K, N, Z), (2K, D)
        slots, _ = self.encoder.posterior(embed, mean, deter)                         # (2K, N, Z)
        z = self.vr_head(slots)                                                       # (2K, D_vr)
        return info_nce(z[:K], z[K:], self.vr_temperature)

    def view_seed(self, n: int) -> tuple[torch.Tensor, torch.Tensor]:
        """The frame-independent start of L_vr's views: prior mean (n, N, Z) and h (n, D) of a
        first frame, exactly what `obs_step` seeds the posterior with where is_first is set (the
        learned initial slots, `HamiltonianSSM.first_step_prior`)."""
        d = self.dynamics
        device = d.initial_deter.device
        prior = d.img_step(d.initial(1), torch.zeros(1, self.action_dim, device=device), mode=True,
                           integrator=d.train_integrator)
        prior = d.first_step_prior(prior, torch.ones(1, dtype=torch.bool, device=device))
        return prior["mean"].expand(n, -1, -1), prior["deter"].expand(n, -1)

    # ------------------------------------------------------------------ open-loop prediction
    def episode_states(self, batch: dict[str, torch.Tensor]) -> tuple[State, int]:
        """The states this model infers along recorded episodes (B, T, ...: image, action with
        a_{t-1} at t, is_first), for the probes that read its latent (H against E, the
        read-outs): the filter's posterior at every frame, and 0, the first frame it covers.
        A model that infers its states otherwise overrides this."""
        post, _ = self.dynamics.observe(self.embed(batch), batch["action"], batch["is_first"])
        return post, 0

    def observe_context(self, batch: dict[str, torch.Tensor]) -> State:
        """The state an open loop starts from after C context frames (B, C, ...): the filter's
        posterior at the last, its mode (evaluation's open loops). is_first of the first
        frame is taken as given; a model that infers its start otherwise overrides this."""
        post, _ = self.dynamics.observe(self.embed(batch), batch["action"], batch["is_first"])
        return self.dynamics.mode({k: v[:, -1] for k, v in post.items()})

    @torch.no_grad()
    def predict_video(self, batch: dict[str, torch.Tensor], context: int = 5) -> torch.Tensor:
        """Observe `context` frames, then imagine the rest with the recorded actions.

        Returns (B, T, H, W, 3) predicted images in [0, 1]: reconstructions for the context
        frames, open-loop predictions afterwards.
        """
        embed = self.embed({k: v[:, :context] for k, v in batch.items()})
        post, _ = self.dynamics.observe(embed, batch["action"][:, :context], batch["is_first"][:, :context])
        recon = self.decode(post)
        state = {k: v[:, -1] for k, v in post.items()}
        preds = [self.decode(s)[:, None] for s in self.dynamics.rollout(state, batch["action"][:, context:])]
        return torch.cat([recon, *preds], 1).clamp(0, 1)


def _sg(state: State) -> State:
    return {k: v.detach() for k, v in state.items()}
