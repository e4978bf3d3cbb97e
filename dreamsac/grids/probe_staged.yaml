# The staged recipe (docs/research.md; NOT the paper's method), as a grid: DreamSAC's world model fitted in three
# stages on the same fixed random-action dataset (every start of every window: the stage
# inherits starts=0 from E2), against DreamerV3 given the same number of
# updates (1000 + 600 + 400 = 2000). Each stage is its own run (fit, fit_stage1, fit_stage2); the
# last one is evaluated and reported.
#   E1 `fit`: the one-step fit of 7n's setting (momenta are the velocity, Delta t 1, a CNN encoder,
#      a narrow prior started from the posterior mean, the decoder from the slots alone);
#   E2 `finetune-h`: only the dynamics (H_phi and g, or the black box) train, against the frozen
#      filter, on latent overshooting over 16 open-loop steps from every start;
#   E3 `finetune-wm`: the decoder learns from the open loop's own states (image overshooting over 16
#      steps) with the dynamics nearly frozen (lr 1e-5), for 400 updates (7t: at 200 one seed in
#      three still lost the fading bob in 23% of the frames; at 424, 8-12% on all three).
# Without E2, E3 learns a blur (7r's control). Cost on 2 cores: about 90 core-minutes per staged
# fit and 17 per DreamerV3 fit, so the 3 seeds x 2 tasks below take about 10 hours (cut `tasks` or
# `seeds` for less).
#     dreamsac sweep probe_staged --local --report
name: probe_staged
root: runs/sweep_probe_staged
preset: [probe]
set: [train.progress=false, train.curve_every=0, train.save_every=100, precision=float32]
tasks: [probe:pendulum, probe:spring]
seeds: [0, 1, 2]
phases: [collect, fit, evaluate]
collect: {episodes: 40, seed: 0, size: 64}
methods:
  # the `staged` preset's settings (configs.yaml), written out: a grid's presets are every job's
  DreamSAC staged, black box (not the paper's method): &staged
    method: dreamsac
    set: [train.updates=1000, dreamsac.dt=1.0, dreamsac.encoder=cnn, dreamsac.imag_integrator=symplectic_euler,
          dreamsac.prior_init_std=0.1, "research.variants=[black_box_velocity,mean_start,slot_decoder]"]
    stages:
      - mode: finetune-h
        set: ["research.variants=[black_box_velocity,mean_start,slot_decoder,latent_overshoot]",
              train.updates=600, research.latent_overshoot.steps=16, research.latent_overshoot.starts=0,
              research.latent_overshoot.scale=1.0, adapt.hamiltonian_lr=1.0e-3]
      - mode: finetune-wm
        set: ["research.variants=[black_box_velocity,mean_start,slot_decoder,overshoot,latent_overshoot]",
              train.updates=400, research.latent_overshoot.steps=16, research.latent_overshoot.scale=1.0,
              research.overshoot.steps=16, research.overshoot.starts=0, research.overshoot.scale=1.0,
              adapt.hamiltonian_lr=1.0e-5]
  DreamSAC staged, H_phi (not the paper's method):   # the Lie H with a unit mass in place of the black box
    <<: *staged
    set: [train.updates=1000, dreamsac.dt=1.0, dreamsac.encoder=cnn, dreamsac.imag_integrator=symplectic_euler,
          dreamsac.prior_init_std=0.1, "research.variants=[velocity,mean_start,slot_decoder]"]
    stages:
      - mode: finetune-h
        set: ["research.variants=[velocity,mean_start,slot_decoder,latent_overshoot]",
              train.updates=600, research.latent_overshoot.steps=16, research.latent_overshoot.starts=0,
              research.latent_overshoot.scale=1.0, adapt.hamiltonian_lr=1.0e-3]
      - mode: finetune-wm
        set: ["research.variants=[velocity,mean_start,slot_decoder,overshoot,latent_overshoot]",
              train.updates=400, research.latent_overshoot.steps=16, research.latent_overshoot.scale=1.0,
              research.overshoot.steps=16, research.overshoot.starts=0, research.overshoot.scale=1.0,
              adapt.hamiltonian_lr=1.0e-5]
  DreamerV3: {method: dreamerv3, set: [train.updates=2000]}
evaluate: {args: [--episodes, 8, --horizons, 16, 50, 100, 200, --windows, 16, --no-tsne]}
cpus_per_job: 1
