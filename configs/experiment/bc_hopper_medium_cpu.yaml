# @package _global_
# CPU preset for this machine (one shared core): bc on the generated hopper_medium data, 3000 gradient steps.
defaults:
  - override /algo: bc
  - override /task: hopper_medium
  - override /callbacks: offline_rl
torch_threads: 1
trainer:
  max_steps: 3000  # gradient iterations (batches)
  log_every_n_steps: 100
