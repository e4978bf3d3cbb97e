# A small grid that runs on 2 CPU cores in under an hour (docs/results/sweep_small/): one task,
# the ID task and one OOD variant, three methods, two seeds, tiny models. It checks that the
# whole pipeline (pretrain -> finetune / train -> evaluate -> report) works; at this budget
# (a few hundred updates per run) the numbers are not expected to reproduce the paper.
name: small
root: runs/sweep_small
preset: [tiny]
set: [train.progress=false, threads=1, train.prefill=300, train.train_ratio=16, train.eval_every=500,
      train.eval_episodes=2, train.log_every=250]
tasks: [dmc:cartpole_swingup]
variants: ["", gravity]
seeds: [0, 1]
phases: [pretrain, finetune, train, evaluate]
methods:
  DreamSAC: {method: dreamsac, explore: symmetry}
  DreamerV3+RND: {method: dreamerv3, explore: rnd, mode: finetune-wm}   # no H: its GRU adapts (docs/adaptation.md)
  DreamerV3+Policy: {method: dreamerv3}
pretrain: {set: [train.steps=1500, explore.t_anneal=500]}
finetune: {mode: finetune, set: [train.steps=1000]}
train: {set: [train.steps=1500]}
evaluate: {args: [--episodes, 2, --max-steps, 150, --windows, 8, --view-states, 4]}
cpus_per_job: 1
