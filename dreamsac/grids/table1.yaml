# Paper Table 1 (world-model prediction MSE at 1M steps), full scale: for GPUs (a Ray cluster).
# Steps are agent steps (DMC action repeat 2). Horizons come from `dreamsac evaluate`'s defaults.
name: table1
root: runs/table1
preset: [12m, paper]
set: [train.progress=false]
tasks: [dmc:cheetah_run, dmc:acrobot_swingup, dmc:hopper_hop, dmc:walker_walk, dmc:humanoid_walk,
        fetch:push, fetch:reach]
variants: [""]
seeds: [0, 1, 2, 3, 4]
phases: [pretrain, train, evaluate]
methods:
  DreamerV3+Policy: {method: dreamerv3}
  DreamerV3+Random: {method: dreamerv3, explore: random}
  DreamerV3+RND: {method: dreamerv3, explore: rnd}
  DreamSAC+Random: {method: dreamsac, explore: random}
  DreamSAC: {method: dreamsac, explore: symmetry}
pretrain: {set: [train.steps=1000000]}
train: {set: [train.steps=1000000]}
evaluate: {args: [--episodes, 10, --windows, 64]}
cpus_per_job: 4
