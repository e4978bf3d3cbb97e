# Paper Table 4 (ablations on the tasks each component serves), full scale: for GPUs.
# Reacher-hard Unseen View (L_vr), Cheetah-run seen env. (prediction MSE, from `evaluate`),
# Walker-walk 1.5x gravity (H_phi).
name: table4
root: runs/table4
preset: [12m, paper]
set: [train.progress=false]
tasks: [dmc:reacher_hard, dmc:cheetah_run, dmc:walker_walk]
variants:
  dmc:reacher_hard: [view]
  dmc:cheetah_run: [""]
  dmc:walker_walk: [gravity]
seeds: [0, 1, 2, 3, 4]
phases: [pretrain, finetune, evaluate]
methods:
  DreamSAC: {method: dreamsac, explore: symmetry}
  DreamSAC w/o L_vr: {method: dreamsac, explore: symmetry, set: [model.loss_scales.vr=0]}
  DreamSAC w/o H_phi: {method: dreamsac, explore: symmetry, set: [dreamsac.hamiltonian=mlp]}
  DreamSAC w/o SAVi: {method: dreamsac, explore: symmetry, set: [dreamsac.encoder=cnn]}
pretrain: {set: [train.steps=1000000]}
finetune: {mode: finetune, set: [train.steps=250000]}
evaluate: {args: [--episodes, 10, --windows, 64]}
cpus_per_job: 4
