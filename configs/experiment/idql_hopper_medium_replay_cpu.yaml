# @package _global_
# CPU preset for this machine (one shared core): idql on the generated hopper_medium_replay data, 4000 gradient steps.
defaults:
  - override /algo: idql
  - override /task: hopper_medium_replay
  - override /callbacks: offline_rl
torch_threads: 1
trainer:
  max_steps: 4000  # gradient iterations (batches)
  log_every_n_steps: 100
callbacks:
  rollout:
    # 256 candidates of the paper's LNResnet cost ~20 GFLOP per decision: too slow for 30 episodes
    # on one shared core, so the CPU evaluation draws 16
    sampling: {candidates: 16}
