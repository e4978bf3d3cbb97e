method: dreamsac
seed: 0
device: auto
precision: float32
threads: 1
env:
  name: probe:spring?params=dm
  size: 32
  repeat: 0
  time_limit: 0
  shadows: false
  num_envs: 1
  reward_type: sparse
  variant: ''
  split: train
model:
  size: small
  deter: 256
  hidden: 128
  stoch: 16
  classes: 16
  unimix: 0.01
  depth: 16
  units: 128
  layers: 1
  bins: 255
  kl_free: 1.0
  loss_scales:
    image: 1.0
    vector: 1.0
    reward: 1.0
    cont: 1.0
    dyn: 0.5
    rep: 0.1
    vr: 1.0
  lr: 0.0003
  eps: 1.0e-08
  clip: 1000.0
  weight_decay: 0.0
  group_lr:
    prior_std: 0.0
    dynamics: 0.0
dreamsac:
  slots: 3
  coord_dim: 16
  slot_dim: 32
  slot_iters: 3
  encoder: savi
  backbone_width: 8
  checkpoint_backbone: false
  post_min_std: 0.1
  hamiltonian: lie
  separable: false
  h_layers: 1
  h_heads: 2
  h_width: 32
  g_hidden: 32
  dt: 0.1
  train_integrator: euler
  imag_integrator: leapfrog
  imag_second_order: true
  energy_metrics_every: 10
  prior_init_std: 1.0
  prior_min_std: 0.01
  vr_frames: 16
  vr_temperature: 0.07
  vr_dim: 128
research:
  variants:
  - separable_mlp
  - sysid
  quadratic_kinetic: {}
  residual_kinetic: {}
  separable_mlp: {}
  metric_kinetic:
    metric_bound: 0.5
  velocity: {}
  black_box: {}
  black_box_velocity: {}
  mean_start: {}
  integrated_first_prior: {}
  prior_noise:
    sigma: 0.1
    dirs: all
  slot_decoder: {}
  overshoot:
    steps: 16
    starts: 1
    scale: 1.0
  latent_overshoot:
    steps: 16
    starts: 1
    scale: 0.5
  hill:
    margin: 0.0
    scale: 1.0
    states: 32
  sysid:
    context: 5
    horizon: 30
    initial_encoder: filter
    decode: q
    integrator: leapfrog
    kl_scale: 0.001
    reverse: false
explore:
  kind: none
  t_anneal: 0.0
  smooth: 0.01
  target_ema: 0.01
  rnd_feat: 64
  rnd_width: 32
  rnd_frames: 64
  members: 5
  lr: 0.0001
  train_task_actor: false
adapt:
  mode: none
  source: ''
  hamiltonian_lr: 1.0e-05
behavior:
  horizon: 15
  discount: 0.997
  lam: 0.95
  actor_grad: reinforce
  entropy: 0.0003
  min_std: 0.1
  max_std: 1.0
  retnorm_decay: 0.99
  retnorm_limit: 1.0
  retnorm_lo: 0.05
  retnorm_hi: 0.95
  slow_critic_fraction: 0.02
  slow_critic_every: 1
  slow_reg: 1.0
  actor_lr: 3.0e-05
  critic_lr: 3.0e-05
  eps: 1.0e-05
  clip: 100.0
  units: 0
  layers: 0
  act: silu
  actor_dist: normal
replay:
  capacity: 1000000
  batch: 16
  length: 35
train:
  steps: 600
  updates: 5000
  prefill: 5000
  train_ratio: 512
  log_every: 100
  eval_every: 0
  eval_episodes: 5
  save_every: 200
  video_every: 0
  curve_every: 0
  max_nonfinite: 10
  progress: true
