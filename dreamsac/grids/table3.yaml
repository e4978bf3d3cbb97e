# Paper Table 3 (in-distribution downstream tasks after pretraining and fine-tuning; the
# DreamerV3+Policy oracle trains from scratch), full scale: for GPUs.
name: table3
root: runs/table3
preset: [12m, paper]
set: [train.progress=false]
tasks: [dmc:hopper_hop, dmc:hopper_stand, dmc:quadruped_run, dmc:quadruped_escape, dmc:walker_stand,
        dmc:walker_walk]
variants: [""]
seeds: [0, 1, 2, 3, 4]
phases: [pretrain, finetune, train]
methods:
  DreamerV3+Policy: {method: dreamerv3}
  DreamerV3+RND: {method: dreamerv3, explore: rnd, mode: finetune-wm}   # no H: its GRU adapts (docs/adaptation.md)
  DreamSAC: {method: dreamsac, explore: symmetry}
pretrain: {set: [train.steps=1000000]}
finetune: {mode: finetune, set: [train.steps=250000]}
train: {set: [train.steps=250000]}
cpus_per_job: 4
