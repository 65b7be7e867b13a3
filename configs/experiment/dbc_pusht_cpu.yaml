# @package _global_
# The CPU DiffusionBC run reported in docs/results.md.
defaults:
  - override /algo: dbc
  - override /net: pearce_mlp_small
  - override /task: pusht
  - override /trainer: cpu
callbacks:
  checkpoint:
    every_n_train_steps: 1000
torch_threads: 1
trainer:
  max_steps: 20000
  log_every_n_steps: 100
