# The probe grid's two_body rows for DreamSAC and DreamerV3, seed 0 only (session 11): the same
# jobs, ids and settings as dreamsac/grids/probe.yaml, written into the same root.
name: probe
root: runs/sweep_probe
preset: [probe]
set: [train.progress=false]
tasks: [probe:two_body]
seeds: [0]
phases: [collect, fit, evaluate]
collect: {episodes: 40, seed: 0, size: 64}
methods:
  DreamSAC: {method: dreamsac}
  DreamerV3: {method: dreamerv3}
fit: {set: [train.steps=1000]}
evaluate: {args: [--episodes, 8, --horizons, 16, 50, 100, 200, --windows, 16, --no-tsne]}
cpus_per_job: 1
