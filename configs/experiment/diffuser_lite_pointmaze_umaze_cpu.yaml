# @package _global_
# CPU preset (one shared core, about 10 minutes of training): a narrow DiffuserLite on PointMaze
# umaze. The goal columns of the observation (4, 5) are frozen in every row of every level, so
# the plans are goal-conditioned through the inpainting mask (docs/results_diffuser_lite.md).
defaults:
  - override /algo: diffuser_lite
  - override /task: pointmaze_umaze
  - override /callbacks: no_rollout
algo:
  params:
    goal_dims: [4, 5]
    position_dims: [0, 1]
    critic: {hidden_dim: 128, n_layers: 2}
    inverse_dynamics: {hidden_dim: 128, n_layers: 2}
    ema_start: 500
    optimizer: {lr: 1.0e-3, schedule: cosine}
net:
  params: {d_model: 64, n_heads: 4, depth: 2, emb_dim: 32}
callbacks:
  checkpoint:
    every_n_train_steps: 1000
    save_top_k: 0
torch_threads: 1
trainer:
  max_steps: 2500
  log_every_n_steps: 100
