# @package _global_
# CPU preset for this machine (one shared core): sfbc on the generated hopper_medium_replay data,
# 4000 gradient steps (the budget DQL and IDQL had in docs/results_offline_rl.md).
defaults:
  - override /algo: sfbc
  - override /task: hopper_medium_replay
  - override /callbacks: offline_rl
torch_threads: 1
trainer:
  max_steps: 4000  # gradient iterations (batches)
  log_every_n_steps: 100
