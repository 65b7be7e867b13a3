# EMA (diffusers-style warm-up), periodic checkpoints for resuming, rollout evaluation.
ema:
  max_decay: 0.9999
  min_decay: 0.0
  inv_gamma: 1.0
  power: 0.75
  start_step: 0
  update_every: 1
checkpoint:
  every_n_train_steps: 1000
  save_last: true
  save_top_k: -1
rollout:
  every_n_steps: null
  at_end: true
  episodes: 50
  num_envs: 10
  max_episode_steps: null
  seed: 100000
  sampling: {}
