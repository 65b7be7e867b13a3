# @package _global_
# CPU preset (one shared core, about 12 minutes of training): a narrow Diffuser on PointMaze medium.
# Evaluation draws 16 candidates with 10 DDPM steps and executes 4 planned actions per plan, so 30
# episodes of 600 steps fit in a few minutes (docs/results_planners.md).
defaults:
  - override /algo: diffuser
  - override /task: pointmaze_medium
  - override /callbacks: no_rollout
algo:
  datamodule_params: {padding: none}
  params:
    goal_dims: [4, 5]
    position_dims: [0, 1]
    value:
      name: HalfJannerUNet1d
      params: {model_dim: 16, emb_dim: 16, dim_mult: [1, 2, 4], kernel_size: 3}
    action_steps: 4
    ema_decay: 0.995
    ema_start: 500
    optimizer: {lr: 1.0e-3, schedule: cosine}
    sampling: {steps: 10, candidates: 16}
net:
  params: {model_dim: 16, emb_dim: 16, dim_mult: [1, 2, 4], kernel_size: 5, attention: false}
callbacks:
  checkpoint:
    every_n_train_steps: 1000
    save_top_k: 0
torch_threads: 1
trainer:
  max_steps: 4500
  log_every_n_steps: 100
