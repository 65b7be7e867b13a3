# @package _global_
# The paper's offline-RL setting for bc: 1e+06 gradient steps at batch 256, checkpoints every 50000.
defaults:
  - override /algo: bc
  - override /task: hopper_medium
  - override /callbacks: offline_rl
trainer:
  max_steps: 1000000
  log_every_n_steps: 1000
callbacks:
  checkpoint:
    every_n_train_steps: 50000
