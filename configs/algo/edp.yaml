# Efficient Diffusion Policy (paper RL table): DQL's networks and losses with the one-step action
# approximation, a 1000-level model (diffusion/edp_default.yaml) sampled by DPM-Solver++ (2M) at
# 15 steps, temperature 0.5, 50 candidates, batch 256, lr 3e-4.
name: edp
datamodule: transition
datamodule_params: {reward_normalization: null}
batch_size: 256
params:
  critic: {hidden_dim: 256, n_layers: 3, act: mish}
  eta: 1.0
  tau: 0.005
  ema_decay: 0.995
  ema_every: 5
  ema_start: 1000
  discount: 0.99
  train_sampling: {solver: dpmsolver++2m, steps: 15}
  optimizer: {lr: 3.0e-4, schedule: cosine, grad_norm: 9.0}
  sampling: {solver: dpmsolver++2m, steps: 15, temperature: 0.5, candidates: 50, selection: argmax}
