# The offline physics-probe study (issue 15; docs/results/probe/): every method fits its world
# model on the same fixed dataset of random-action episodes (`dreamsac collect`) for the same
# number of updates, with no environment and no actor-critic; each fit is then scored open loop
# at H = 16, 50, 100, 200 (foreground MSE, probe position error, latent state read-out, the
# learned-vs-true energy correlation, sigma_H Euler vs leapfrog). Finally the pendulum models
# adapt offline to a dataset of the gravity variant (g x 1.5), scored every 50 updates.
#     dreamsac sweep probe --local --report      (or without --local: Ray, one job per core)
name: probe
root: runs/sweep_probe
preset: [probe]
set: [train.progress=false]
tasks: [probe:pendulum, probe:spring, probe:two_body]
seeds: [0, 1, 2]
phases: [collect, fit, evaluate, adapt]
collect: {episodes: 40, seed: 0, size: 64}
methods:
  DreamSAC: {method: dreamsac}
  DreamSAC w/o H_phi: {method: dreamsac, set: [dreamsac.hamiltonian=mlp]}
  DreamSAC black-box dynamics: {method: dreamsac, set: ["research.variants=[black_box]"]}
  DreamerV3: {method: dreamerv3}
fit: {set: [train.updates=1000]}
evaluate: {args: [--episodes, 8, --horizons, 16, 50, 100, 200, --windows, 16, --no-tsne]}
adapt:
  tasks: [probe:pendulum]
  variant: gravity
  methods: {DreamSAC: [finetune, finetune-wm], DreamerV3: [finetune-wm]}
  # the same learning rate for H, g and the RSSM prior as for the rest (the paper's 1e-5 moves
  # nothing in a few hundred updates); equal updates for every method and mode
  set: [train.updates=400, train.curve_every=50, train.save_every=100, adapt.hamiltonian_lr=3.0e-4]
cpus_per_job: 1
