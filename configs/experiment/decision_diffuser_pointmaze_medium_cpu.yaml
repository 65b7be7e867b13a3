# @package _global_
# CPU preset (one shared core, about 12 minutes of training): a narrow Decision Diffuser on
# PointMaze medium, re-planning at every step with 10 DDIM steps (docs/results_planners.md).
defaults:
  - override /algo: decision_diffuser
  - override /task: pointmaze_medium
  - override /callbacks: no_rollout
algo:
  datamodule_params: {padding: none}
  params:
    goal_dims: [4, 5]
    position_dims: [0, 1]
    condition: {name: fourier_scalar, embed_dim: 64, dropout: 0.25}
    inverse_dynamics: {hidden_dim: 256, n_layers: 2, act: relu, dropout: 0.0}
    ema_decay: 0.995
    ema_start: 500
    optimizer: {lr: 5.0e-4, schedule: cosine}
    sampling: {steps: 10}
net:
  params: {emb_dim: 64, d_model: 64, n_heads: 4, depth: 2, dropout: 0.0}
callbacks:
  checkpoint:
    every_n_train_steps: 1000
    save_top_k: 0
torch_threads: 1
trainer:
  max_steps: 5500
  log_every_n_steps: 100
