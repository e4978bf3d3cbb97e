"""Downstream adaptation from a pretrained checkpoint (paper §3.4, Supp. C.5).

    zero-shot (Option A)  the whole world model is frozen; a new reward head, actor and critic
                          learn the extrinsic task, the policy entirely in frozen imagination
    finetune  (Option B)  the paper's loop: H_phi and g(q) fine-tune at adapt.hamiltonian_lr
                          (1e-5) and every other world-model part is frozen (encoder, GRU, prior
                          variance and initial slots, decoder, continue head); a new reward
                          head, actor and critic train. For dreamerv3 the RSSM prior net plays
                          H's part (its GRU stays frozen)
    finetune-h            finetune plus the continue head at the world-model LR (for a target
                          task whose episodes end differently)
    finetune-wm           the encoder frozen, H_phi and g at adapt.hamiltonian_lr, and the rest
                          of the world model (GRU, prior variance, decoder, continue head) at the
                          world-model LR: a reading of Option B that names only what the paper
                          names frozen and slow
The intrinsic actor-critic and exploration models of the pretrained run are discarded. Freezing
is `requires_grad = False` plus optimiser parameter groups; the table of what is frozen,
trainable or re-initialised (and at which LR) is printed and written to RUN/adaptation.json.
"""

from __future__ import annotations

import json
from pathlib import Path

from dreamsac import checkpoint as ckpt
from dreamsac.checkpoint import atomic_write_text
from dreamsac.config import source_checkpoint
from dreamsac.errors import ConfigError, DreamsacError
from dreamsac.agent import wm_param_groups
from dreamsac.optim import adamw_factory
from dreamsac.world_model.ssm import GROUPS, group_of  # noqa: F401  (group_of: part of this module's API)

MODES = ("zero-shot", "finetune", "finetune-h", "finetune-wm")
FINETUNE_MODES = MODES[1:]           # the modes that train the dynamics (`fit --from`, grid stages)


def plan(mode: str, model_lr: float, hamiltonian_lr: float) -> dict[str, float | None]:
    """Learning rate of each world-model group of `GROUPS` (None = frozen) under `mode`."""
    if mode not in MODES:
        raise ConfigError(f"unknown adapt.mode '{mode}'; valid: {list(MODES)}")
    lrs: dict[str, float | None] = {g: None for g in GROUPS}
    lrs["reward"] = model_lr                          # the new reward head, in every mode
    if mode == "zero-shot":
        return lrs
    lrs["dynamics"] = hamiltonian_lr                  # H_phi and g (dreamerv3: the RSSM prior net)
    if mode in ("finetune-h", "finetune-wm"):
        lrs["cont"] = model_lr
    if mode == "finetune-wm":
        lrs.update(deter=model_lr, prior=model_lr, decoder=model_lr)
    return lrs


def transfer(agent, state: dict, cfg) -> None:
    """Copy the pretrained world model into `agent`, except the reward head (re-initialised).
    Parameters the source lacks are refused, except the world model's neutral extensions
    (`WorldModel.neutral_extensions`: e.g. the `metric_kinetic` variant's mass factor, which starts
    at the unit mass), so a `quadratic_kinetic` run can be adapted with a learned mass."""
    if state.get("method") != cfg.method:
        raise DreamsacError(f"the checkpoint is of method '{state.get('method')}', not '{cfg.method}'; "
                         f"adapt a checkpoint with the method it was trained with")
    own = agent.state_dict()
    source = {k: v for k, v in state["agent"].items() if k.startswith("wm.") and not k.startswith("wm.reward_head.")}
    neutral = tuple(f"wm.{p}" for p in agent.wm.neutral_extensions())
    missing = [k for k in own if k.startswith("wm.") and not k.startswith("wm.reward_head.") and k not in source]
    kept = [k for k in missing if k.startswith(neutral)]            # e.g. a learned mass added to a
    missing = [k for k in missing if k not in kept]                    # quadratic-kinetic H: starts as I
    wrong = [f"{k} {tuple(v.shape)} vs {tuple(own[k].shape)}" for k, v in source.items()
             if k in own and v.shape != own[k].shape]
    extra = [k for k in source if k not in own]
    if missing or wrong or extra:
        raise DreamsacError("the checkpoint's world model does not fit this model (different size, "
                         "env or action space?): " + "; ".join(
                             ([f"shape {', '.join(wrong[:3])}"] if wrong else []) +
                             ([f"missing {', '.join(missing[:3])}"] if missing else []) +
                             ([f"unexpected {', '.join(extra[:3])}"] if extra else [])))
    own.update(source)
    agent.load_state_dict(own)
    if kept:
        print(f"  not in the checkpoint, kept at their neutral start (the model computes what the source did): "
              f"{', '.join(sorted({k.rsplit('.', 1)[0] for k in kept}))}")


def freeze(agent, cfg) -> list[dict]:
    """Apply requires_grad and rebuild the world-model optimiser with the plan's rates, through
    the same parameter-group function as training (`agent.wm_param_groups`)."""
    lrs = plan(cfg.adapt.mode, cfg.model.lr, cfg.adapt.hamiltonian_lr)
    groups: dict[str, list] = {g: [] for g in GROUPS}
    prefixes = agent.wm.param_groups()
    for name, param in agent.wm.named_parameters():
        group = group_of(name, prefixes)
        param.requires_grad_(lrs[group] is not None)
        groups[group].append(param)
    m = cfg.model
    agent.wm_opt = adamw_factory(agent.device)(wm_param_groups(agent.wm, cfg, lrs), m.lr, eps=m.eps,
                                               weight_decay=m.weight_decay)
    rows = []
    for g, ps in groups.items():
        if ps:
            status = "re-initialised" if g == "reward" else ("frozen" if lrs[g] is None else "fine-tuned")
            rows.append({"module": f"wm/{g}", "status": status, "lr": lrs[g], "params": sum(p.numel() for p in ps)})
    b = cfg.behavior
    ac = getattr(agent, "ac", None)  # none in `dreamsac fit --from`, which trains the world model alone
    for name, mod, lr in (("actor", ac and ac.actor, b.actor_lr), ("critic", ac and ac.critic, b.critic_lr)):
        if mod is not None:
            rows.append({"module": name, "status": "re-initialised", "lr": lr,
                         "params": sum(p.numel() for p in mod.parameters())})
    return rows


def prepare(agent, cfg, logdir: Path, load_source: bool) -> list[dict]:
    """Load the source world model (new runs only), freeze, log and record the plan."""
    if load_source:
        transfer(agent, ckpt.load_checkpoint(source_checkpoint(cfg.adapt.source)), cfg)
    rows = freeze(agent, cfg)
    print(f"adaptation ({cfg.adapt.mode}) from {cfg.adapt.source}:")
    for r in rows:
        lr = "-" if r["lr"] is None else f"{r['lr']:.0e}"
        print(f"  {r['module']:<12} {r['status']:<15} lr {lr:<6} {r['params']:>10,d} params")
    atomic_write_text(logdir / "adaptation.json", json.dumps({"mode": cfg.adapt.mode, "source": cfg.adapt.source,
                                                              "env": cfg.env.name, "variant": cfg.env.variant,
                                                              "split": cfg.env.split, "modules": rows}, indent=2) + "\n")
    return rows
