# Every DreamSAC setting lives here. `defaults` is the base; named presets are merged over it
# in the order given on the command line (`--preset tiny debug`), then `--set key=value`
# overrides. `model.size` picks a row of `sizes`, which is applied before the presets, so a
# preset or override may still change a single width. See docs/config.md.

defaults:
  method: dreamerv3          # dreamerv3 (the baseline) | dreamsac (Hamiltonian slot world model)
  seed: 0
  device: auto               # auto | cpu | cuda | cuda:N
  precision: float32         # float32 | bfloat16 (autocast) | auto (bfloat16 on bf16 GPUs and AMX or AVX-512 BF16 CPUs); docs/performance.md
  threads: 0                 # torch intra-op threads on CPU; 0 = leave torch's default

  env:
    name: dmc:walker_walk
    size: 64                 # square image side
    repeat: 0                # action repeat; 0 = the suite's default (DMC 2, Fetch 1)
    time_limit: 0            # agent steps per episode; 0 = the suite's default (DMC 500, Fetch 50)
    shadows: true            # false renders ~4x faster here, but images differ from standard DMC
    num_envs: 1              # parallel training environments (one process each when > 1)
    reward_type: sparse      # Fetch only: sparse | dense
    variant: ""              # OOD variant (docs/envs.md): view goal objects gravity friction heavy dist
    split: train             # train | test side of the variant (training and evaluation episodes)

  model:
    size: tiny               # a row of `sizes` below
    deter: 64                # GRU state size           } these five are set by the
    hidden: 64               # RSSM hidden layer width  } `model.size` row; a preset or
    stoch: 32                # number of categorical latents
    classes: 32              # classes per latent
    unimix: 0.01             # uniform mix of latent and action categoricals
    depth: 8                 # CNN channels, 1st stage  } --set may still change one
    units: 64                # MLP width (heads, actor, critic)
    layers: 1                # MLP hidden layers (heads, actor, critic)
    bins: 255                # twohot bins for reward and critic
    kl_free: 1.0             # free bits (nats), per time step after summing over latents
    loss_scales: {image: 1.0, vector: 1.0, reward: 1.0, cont: 1.0, dyn: 0.5, rep: 0.1,
                  vr: 1.0}   # vr = gamma of L_vr (dreamsac only; 0 = the "w/o L_vr" ablation)
    lr: 1.0e-4
    eps: 1.0e-8
    clip: 1000.0             # global grad-norm clip of the world model
    weight_decay: 0.0
    group_lr: {prior_std: 0.0, dynamics: 0.0}   # learning rates of two parameter groups alone
                             # (0 = model.lr): prior_std = Sigma_phi (dreamsac) |
                             # dynamics = H_phi and g(q) (dreamsac) or the RSSM prior (dreamerv3);
                             # not in the paper (docs/research.md). Adaptation uses the same groups.

  # The DreamSAC world model (method: dreamsac); paper Supp. C.2; choices where it is silent: docs/decisions.md.
  dreamsac:
    slots: 6                 # N object slots
    coord_dim: 64            # q and p each; a slot is z = [q, p] of 2 x coord_dim
    slot_dim: 128            # Slot Attention width (D_slot)
    slot_iters: 3
    encoder: savi            # savi | cnn ("w/o SAVi" ablation)
    backbone_width: 64       # truncated ResNet-18 stem width (stage 2 has twice this)
    checkpoint_backbone: false  # recompute the backbone in backward: 0.78x memory, ~+10% time (estimate; docs/performance.md)
    post_min_std: 0.1
    hamiltonian: lie         # lie (SE(3)-invariant Lie Transformer) | mlp ("w/o H_phi" ablation)
    separable: false         # H = K(p) + V(q), both invariant (leapfrog is symplectic only then; not in the paper)
    h_layers: 4
    h_heads: 4
    h_width: 128
    g_hidden: 128            # input matrix g(q): 3-layer MLP
    dt: 0.1
    train_integrator: euler  # euler | leapfrog | symplectic_euler, inside the posterior filter (world-model training)
    imag_integrator: leapfrog  # euler | leapfrog | symplectic_euler, in imagination and evaluation
    imag_second_order: true  # the backprop actor's gradient through dH/dq, dH/dp in imagination (exact);
                             # false: dH terms are constants to it, ~2x cheaper imagination (docs/performance.md)
    energy_metrics_every: 10   # log dyn/* energy metrics every N updates (they cost ~4% of an update)
    prior_init_std: 1.0      # initial value of the learned prior std Sigma_phi
    prior_min_std: 0.01
    vr_frames: 32            # K replay frames per update for L_vr (two augmented views each)
    vr_temperature: 0.07     # InfoNCE temperature tau
    vr_dim: 128              # projection-head width of the slot embedding

  # Research variants of the world model: experiments that are not the paper's method
  # (dreamsac/research/, docs/research.md). `variants` names the ones applied, in order; each
  # subtree below is that variant's keyword arguments, read only when it is named.
  research:
    variants: []             # e.g. [velocity, mean_start, latent_overshoot]; [] = the paper's world model
    quadratic_kinetic: {}    # H = |p|^2/2 + V(q): dq/dt = p from the start
    residual_kinetic: {}     # H = |p|^2/2 + H_phi(q, p)
    separable_mlp: {}        # H = K(p) + V(q), two MLPs on the flattened slots (HGN++'s; h_layers x h_width)
    metric_kinetic: {metric_bound: 0.5}   # H = p^T M(q)^-1 p / 2 + V(q), |L(q) - I| < b (0: unbounded); lie H
    velocity: {}             # p_t = (q_t - q_{t-1}) / dt, H = |p|^2/2 + V(q), symplectic Euler in training
    black_box: {}            # mu = Z + MLP(Z, a) in place of H and g (a control)
    black_box_velocity: {}   # velocity momenta, the black box gives the kick
    mean_start: {}           # the filter's prior step starts from the posterior mean (regression dilution)
    integrated_first_prior: {}  # the first prior is H integrated from z_0 (runs saved before N(z_0, Sigma_0))
    prior_noise: {sigma: 0.1, dirs: all}  # the KLs' prior is stepped from q + sigma eps; dirs: all | across
    slot_decoder: {}         # p(x | Z): the decoder reads the slots alone (dreamsac)
    overshoot: {steps: 16, starts: 1, scale: 1.0}   # open-loop image loss over K steps; starts S per
                             # sequence (0 = every start)
    latent_overshoot: {steps: 16, starts: 1, scale: 0.5}   # PlaNet's latent overshooting (both methods)
    hill: {margin: 0.0, scale: 1.0, states: 32}   # penalty on V's hills across the motion (unit-mass H)
    sysid: {context: 5, horizon: 30, initial_encoder: filter, decode: q, integrator: leapfrog, kl_scale: 0.001,
            reverse: false}   # system identification (HGN's objective): infer Z from `context` frames (filter |
                             # stacked), integrate H open loop `horizon` steps, decode from q (q | qp), sum the
                             # reconstruction, kl_scale x KL on the initial state; reverse: time-reversed chunks
                             # of zero-action data; needs replay.length >= context + horizon

  # Unsupervised pretraining (`dreamsac pretrain`); paper section 3.3, Supp. B.4; docs/exploration.md.
  explore:
    kind: none               # none (task reward) | symmetry | rnd | icm | plan2explore | random
    t_anneal: 0.0            # env steps of the RND -> r_sym annealing; 0 = the task's default (docs/exploration.md)
    smooth: 0.01             # lambda_s of the action-smoothness penalty in r_sym, against the work term in units
                             # of its running RMS (docs/exploration.md)
    target_ema: 0.01         # H_target <- (1 - rate) H_target + rate H_phi, every update
    rnd_feat: 64             # RND target / predictor output size
    rnd_width: 32            # RND conv width
    rnd_frames: 64           # replay frames per update for RND (predictor loss, regressed values)
    members: 5               # Plan2Explore ensemble size
    lr: 1.0e-4               # RND predictor, RND value head, ICM and ensemble
    train_task_actor: false  # also train the task actor-critic during pretraining

  # Downstream adaptation (`dreamsac finetune`); paper section 3.4, Supp. C.5; docs/adaptation.md.
  adapt:
    mode: none               # none | zero-shot (Option A) | finetune (Option B, the paper's loop: only H, g) |
                             # finetune-h (and the continue head) | finetune-wm (all but the encoder; docs/adaptation.md)
    source: ""               # the pretrained run directory or checkpoint (set by dreamsac finetune)
    hamiltonian_lr: 1.0e-5   # every finetune mode: H_phi and g(q) (dreamsac) or the RSSM prior (dreamerv3)

  behavior:
    horizon: 15
    discount: 0.997          # 1 - 1/333
    lam: 0.95
    actor_grad: reinforce    # reinforce (DreamerV3 2024 / journal, which the paper cites: every action space) |
                             # dynamics (backprop through the world model) | auto (DreamerV3 2023: dynamics for
                             # continuous actions, reinforce for discrete); docs/dreamerv3.md
    entropy: 3.0e-4
    min_std: 0.1
    max_std: 1.0
    retnorm_decay: 0.99
    retnorm_limit: 1.0       # returns are divided by max(limit, P95 - P5)
    retnorm_lo: 0.05
    retnorm_hi: 0.95
    slow_critic_fraction: 0.02
    slow_critic_every: 1
    slow_reg: 1.0            # weight of the regulariser toward the slow critic
    actor_lr: 3.0e-5
    critic_lr: 3.0e-5
    eps: 1.0e-5
    clip: 100.0
    units: 0                 # actor and critic MLP width; 0 = model.units (the paper's: 256, Supp. C.2)
    layers: 0                # actor and critic MLP hidden layers; 0 = model.layers (the paper's: 4)
    act: silu                # actor and critic activation: silu (DreamerV3's, as the world model's heads) | elu
                             # (the paper's); each hidden layer is Linear -> LayerNorm -> act
    actor_dist: normal       # normal: DreamerV3's bounded Normal(tanh(mu), std) | tanh_normal: the paper's
                             # tanh-Gaussian tanh(u), u ~ Normal(5 tanh(mu / 5), std) (docs/dreamerv3.md)

  replay:
    capacity: 1000000        # agent steps kept in memory (oldest episodes evicted)
    batch: 16
    length: 64

  train:
    steps: 1000000           # agent (policy) steps; environment frames = steps x action repeat
    updates: 0               # `dreamsac fit`: world-model updates (0 = train.steps, as fits counted before this key)
    prefill: 5000            # random-policy agent steps before training starts
    train_ratio: 512         # replayed steps per agent step (DreamerV3's definition)
    log_every: 1000
    eval_every: 10000
    eval_episodes: 5
    save_every: 10000
    video_every: 0           # write an open-loop prediction strip every N steps (0 = at exit only)
    curve_every: 0           # `dreamsac fit`: score the model every N updates into curve.jsonl (0 = never)
    max_nonfinite: 10        # stop after this many updates in a row with a non-finite loss or gradient (0 = never)
    progress: true

# Model sizes, named by trainable parameters with 32x32 latents and a 6-dim action (printed by
# benchmarks/bench_update.py). DreamerV3's 2024 12M row (deter 2048, 32x16 latents) relies on a
# block-diagonal GRU; with the 2023 paper's plain GRU and 32x32 latents, deter 1024 gives 12.8M.
sizes:
  tiny: {deter: 64, hidden: 64, depth: 8, units: 64, layers: 1}       # 0.4M (8x8 latents)
  small: {deter: 512, hidden: 256, depth: 16, units: 256, layers: 2}  # 8.2M
  12m: {deter: 1024, hidden: 256, depth: 16, units: 256, layers: 2}   # 12.8M
  18m: {deter: 1024, hidden: 384, depth: 24, units: 384, layers: 2}   # 18.5M
  # NM512/dreamerv3-torch's default model (benchmarks/bench_update.py --match dreamerv3-torch)
  dv3torch: {deter: 512, hidden: 512, depth: 32, units: 512, layers: 2}  # 15.7M

# Blocks that several presets share, written once (YAML anchors; the loader reads only
# `defaults`, `sizes` and `presets`).
blocks:
  tiny_model: &tiny_model {size: tiny, stoch: 8, classes: 8, bins: 63}
  tiny_slots: &tiny_slots {slots: 3, coord_dim: 16, slot_dim: 32, backbone_width: 8, h_layers: 1, h_heads: 2,
                           h_width: 32, g_hidden: 32}
  # a ~2.5M-parameter DreamerV3 for CPU learning checks and the probe study
  cpu_model: &cpu_model {size: small, deter: 256, hidden: 128, stoch: 16, classes: 16, depth: 16, units: 128,
                         layers: 1}
  cpu_run: &cpu_run {shadows: false, num_envs: 1}

presets:
  # Tiny everything: CPU tests and the README demo. Not expected to learn much.
  tiny:
    model: *tiny_model
    dreamsac: *tiny_slots
    replay: {batch: 4, length: 16}
    train: {prefill: 100, train_ratio: 64, log_every: 100, eval_every: 0, eval_episodes: 1,
            save_every: 0}
    env: {shadows: false}

  # The README demo (`make demo`: DreamSAC on probe:pendulum): about three minutes on 2 CPU cores.
  demo:
    model: *tiny_model
    dreamsac: {<<: *tiny_slots, vr_frames: 16}
    replay: {batch: 8, length: 32}
    train: {steps: 800, prefill: 300, train_ratio: 32, log_every: 200, eval_every: 0,
            eval_episodes: 1, save_every: 400}
    env: {shadows: false}

  # The offline physics-probe study (`dreamsac sweep probe`, docs/results/probe/): the
  # cpu_learn_fast DreamerV3 model and the tiny DreamSAC slots/H, one learning rate for all.
  probe:
    model: {<<: *cpu_model, lr: 3.0e-4}
    dreamsac: {<<: *tiny_slots, vr_frames: 16}
    replay: {batch: 16, length: 32}
    train: {steps: 600, log_every: 100, save_every: 200, eval_every: 0}
    env: {shadows: false}
    precision: auto           # bf16 where it is fast (AMX or AVX-512 BF16 CPU, bf16 GPU), else fp32
    threads: 1

  # The staged recipe of the probe study (docs/research.md): NOT the paper's method. A black-box
  # prior with velocity momenta, Delta t 1, a CNN encoder, a narrow prior started from the posterior
  # mean and the decoder reading the slots alone, fitted one step at a time; the grid
  # `probe_staged` then trains its open loop in two more stages. Add `--set
  # research.variants=[velocity,mean_start,slot_decoder]` for the same recipe with H_phi.
  staged:
    dreamsac: {dt: 1.0, encoder: cnn, imag_integrator: symplectic_euler, prior_init_std: 0.1}
    research: {variants: [black_box_velocity, mean_start, slot_decoder]}

  # System identification (docs/research.md), NOT the paper's method: DreamSAC's world model with
  # H fitted over a 30-step open loop from 5 context frames, decoded from q (add after `probe`).
  sysid:
    method: dreamsac
    research: {variants: [sysid]}
    replay: {length: 35}

  # An HGN++-style reference (Botev et al. 2021) built from this package's parts, NOT the paper's
  # method: 5 frames stacked into one Gaussian over a 16 + 16 latent, H = K(p) + V(q) as two
  # 5 x 250 MLPs, leapfrog at latent dt 0.125 in training and imagination, decoded from q, KL
  # on the initial state at 1e-3, no L_vr; `dreamsac fit` / `evaluate` only (its filter is not
  # trained, so it does not act). Add after a size preset: `--preset probe hgn`, or give
  # `--method hgn`, which merges this preset after the others.
  hgn:
    method: dreamsac
    model: {lr: 1.5e-4, loss_scales: {vr: 0.0}}
    dreamsac: {slots: 1, coord_dim: 16, encoder: cnn, dt: 0.125, h_layers: 5, h_width: 250,
               train_integrator: leapfrog, imag_integrator: leapfrog}
    research: {variants: [separable_mlp, sysid],
               sysid: {context: 5, horizon: 30, initial_encoder: stacked, decode: q, integrator: leapfrog,
                       kl_scale: 0.001}}
    replay: {length: 35}

  # DreamerV3 12M-parameter model with the paper's batch; for a GPU.
  12m:
    model: {size: 12m}

  # Every setting the DreamSAC paper states (Supp. C: Table 7 "Hyperparameters used for DreamSAC
  # training", C.2 architectures, the pseudocode's adaptation), on top of a size preset; each is stated here,
  # also where it is the default, so that it holds after any preset before it (sources: docs/config.md).
  # Not the method (the baselines share these settings) nor the adaptation's 5e5 steps
  # (`dreamsac finetune ... --set train.steps=5e5`).
  paper:
    model: {lr: 1.0e-4, clip: 100.0, group_lr: {prior_std: 0.0, dynamics: 0.0},
            loss_scales: {image: 1.0, vector: 1.0, reward: 1.0, cont: 1.0, dyn: 0.5, rep: 0.1, vr: 1.0}}
    dreamsac: {slots: 6, slot_iters: 3, slot_dim: 128, coord_dim: 64, encoder: savi, hamiltonian: lie,
               h_layers: 4, h_heads: 4, h_width: 128, g_hidden: 128, dt: 0.1,
               train_integrator: euler, imag_integrator: leapfrog, vr_temperature: 0.07}
    research: {variants: []}   # the paper's world model: no research variant
    explore: {smooth: 0.01, t_anneal: 0.0}
    adapt: {hamiltonian_lr: 1.0e-5}
    behavior: {actor_lr: 3.0e-5, critic_lr: 3.0e-5, clip: 100.0, units: 256, layers: 4, act: elu,
               actor_dist: tanh_normal}
    replay: {batch: 50, length: 64}
    train: {steps: 2000000}

  # CPU learning check (docs/results): a ~2.5M-parameter model, 1 update per 8 agent steps.
  cpu_learn:
    model: *cpu_model
    replay: {batch: 16, length: 32}
    train: {steps: 50000, prefill: 2500, train_ratio: 64, log_every: 1000, eval_every: 5000,
            eval_episodes: 5, save_every: 5000}
    env: *cpu_run
    precision: auto           # bf16 where it is fast (AMX or AVX-512 BF16 CPU, bf16 GPU), else fp32
    threads: 1

  # The same model with larger learning rates, a shorter discount and one update per 2 agent
  # steps: a deviation from DreamerV3's defaults so that it learns within 2 CPU hours. With
  # `--set env.repeat=8 train.train_ratio=512` it learns cartpole swingup (greedy 311 vs random
  # 116 after 5k updates); with the default action repeat 2 it did not (docs/results/notebook/01-cartpole-learning-check.md).
  cpu_learn_fast:
    model: {<<: *cpu_model, lr: 3.0e-4}
    behavior: {actor_lr: 2.0e-4, critic_lr: 2.0e-4, discount: 0.99}
    replay: {batch: 16, length: 32}
    train: {steps: 20000, prefill: 2500, train_ratio: 256, log_every: 500, eval_every: 2500,
            eval_episodes: 3, save_every: 2500}
    env: *cpu_run
    precision: auto           # bf16 where it is fast (AMX or AVX-512 BF16 CPU, bf16 GPU), else fp32
    threads: 1
