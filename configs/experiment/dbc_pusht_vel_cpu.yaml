# @package _global_
# DiffusionBC on PushT with the paper's velocity-style control: actions are learned as offsets
# from the current agent position (obs columns 0, 1) and turned back into PD targets at act().
defaults:
  - override /algo: dbc
  - override /net: pearce_mlp_small
  - override /task: pusht
  - override /trainer: cpu
algo:
  relative_action: [0, 1]
callbacks:
  checkpoint:
    every_n_train_steps: 1000
torch_threads: 1
trainer:
  max_steps: 5000
  log_every_n_steps: 100
