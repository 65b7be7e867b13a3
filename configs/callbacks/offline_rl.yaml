# Offline-RL runs: checkpoints every 1000 gradient iterations, 30 evaluation episodes at the end
# (seeds from 10000, as in docs/results_offline_rl.md). The algorithms keep their own EMA copies.
defaults:
  - default
  - _self_
checkpoint:
  every_n_train_steps: 1000
  save_top_k: 0
rollout:
  episodes: 30
  num_envs: 10
  seed: 10000
