# The system-identification study (issue 41; docs/research.md, results in docs/results/probe/):
# every method fits its world model on the same fixed dataset of zero-action episodes (energy
# conserved, like HGN's data), 32 x 32, for the same number of updates, and is scored open loop
# (VPT, position error at H = 16 / 100, Pearson(H, E), the read-out R^2).
#   DreamerV3                    the baseline
#   DreamSAC                     the paper's filter objective (known not to predict: results)
#   DreamSAC sysid (Lie H)       research variant sysid with the paper's Lie-Transformer H
#   DreamSAC sysid (separable)   sysid with HGN++'s H = K(p) + V(q) as two MLPs
#   HGN reference                --method hgn: an HGN++-style model from this package's parts
# Cost on 2 cores (probe preset, one thread each): about 0.5 s per update for DreamerV3, 0.8 for
# the HGN reference and 2.4 for DreamSAC sysid (measured beside other work), so the whole grid
# (2 tasks x 3 seeds x 5 methods x 5000 updates) takes days here; it resumes, and `tasks`,
# `seeds` and `fit` can be cut.
#     dreamsac sweep probe_sysid --local --report
name: probe_sysid
root: runs/sweep_probe_sysid
preset: [probe]
set: [train.progress=false, train.save_every=100, env.size=32, replay.length=35, precision=float32]
# the spring at the DM suite's setting (ball radius 0.40, grey): every model learned it by 4,000
# updates, where the default spring's small ball collapsed to the mean frame
tasks: [probe:pendulum, "probe:spring?params=dm"]
seeds: [0, 1, 2]
phases: [collect, fit, evaluate]
collect: {episodes: 120, seed: 0, size: 32, steps: 120, policy: zero}
methods:
  DreamerV3: {method: dreamerv3}
  DreamSAC: {method: dreamsac}
  DreamSAC sysid (Lie H): {method: dreamsac, preset: [sysid]}
  DreamSAC sysid (separable H): {method: dreamsac, preset: [sysid], set: ["research.variants=[separable_mlp,sysid]"]}
  HGN reference: {method: hgn}
fit: {set: [train.updates=5000]}  # the HGN reference met its pendulum target at 5,000
# the fits saw zero actions, so `evaluate` (its --policy auto) scores them on zero-action episodes;
# 24 episodes and windows: with 6 and 12 the position error's ranking against copy flipped
evaluate: {args: [--episodes, 24, --horizons, 16, 30, 100, --windows, 24, --no-tsne]}
cpus_per_job: 1
