# @package _global_
# CPU preset for AdaptDiffuser's rounds on PointMaze umaze (configs/adapt/pointmaze_umaze_cpu.yaml):
# the narrow Diffuser of experiment/diffuser_pointmaze_umaze_cpu.yaml, goal-conditioned through the
# goal columns of the mask, with a small discriminator, pre-trained for 2000 iterations.
defaults:
  - override /algo: adapt_diffuser
  - override /task: pointmaze_umaze
  - override /callbacks: no_rollout
algo:
  datamodule_params: {padding: none}
  params:
    goal_dims: [4, 5]
    position_dims: [0, 1]
    value:
      name: HalfJannerUNet1d
      params: {model_dim: 16, emb_dim: 16, dim_mult: [1, 2, 4], kernel_size: 3}
    discriminator: {hidden_dim: 128, n_layers: 2}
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
  max_steps: 2000
  log_every_n_steps: 100
