# Paper Table 2 (OOD reward after 2M pretraining + 500K adaptation env steps, 5 seeds), full
# scale: for GPUs. Steps are agent steps (DMC action repeat 2: 1M and 250K; Fetch repeat 1 runs
# the same number of agent steps). Each variant pretrains on its train split.
name: table2
root: runs/table2
preset: [12m, paper]
set: [train.progress=false]
tasks: [dmc:reacher_hard, fetch:reach, fetch:push, dmc:walker_walk, dmc:cheetah_run]
variants:
  dmc:reacher_hard: [view, goal]
  fetch:reach: [goal]
  fetch:push: [objects]
  dmc:walker_walk: [gravity, dist]
  dmc:cheetah_run: [friction, dist]
seeds: [0, 1, 2, 3, 4]
phases: [pretrain, finetune, train, evaluate]
methods:
  DreamerV3+Policy: {method: dreamerv3}
  DreamerV3+RND 0-shot: {method: dreamerv3, explore: rnd, mode: zero-shot, share: DreamerV3+RND}
  DreamerV3+RND: {method: dreamerv3, explore: rnd, mode: finetune-wm}   # no H: its GRU adapts (docs/adaptation.md)
  DreamSAC 0-shot: {method: dreamsac, explore: symmetry, mode: zero-shot, share: DreamSAC}
  DreamSAC: {method: dreamsac, explore: symmetry}
pretrain: {set: [train.steps=1000000]}
finetune: {mode: finetune, set: [train.steps=250000]}
train: {set: [train.steps=250000]}
evaluate: {args: [--episodes, 10, --windows, 64]}
cpus_per_job: 4
