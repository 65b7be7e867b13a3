# @package _global_
# The paper's SynthER setting on hopper_medium_replay: width 1024 x 6 blocks, 1e5 gradient steps at
# batch 256. A synthesizer has no rollout score: upsample afterwards with `dmzoo synthesize`.
defaults:
  - override /algo: synther
  - override /task: hopper_medium_replay
  - override /callbacks: no_rollout
trainer:
  max_steps: 100000
  log_every_n_steps: 1000
callbacks:
  checkpoint:
    every_n_train_steps: 10000
