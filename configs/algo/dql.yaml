# Diffusion Q-Learning (paper RL table): DQL_MLP actor (net/dql_default.yaml), DDPM with 5 steps
# (diffusion/dql_default.yaml), temperature 0.5, 50 candidates ranked by Q, batch 256, lr 3e-4;
# the paper trains 2e6 gradient steps (experiment=dql_hopper_medium).
name: dql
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
  train_sampling: {solver: ddpm, steps: 5}
  optimizer: {lr: 3.0e-4, schedule: cosine, grad_norm: 9.0}
  sampling: {solver: ddpm, steps: 5, temperature: 0.5, candidates: 50, selection: argmax}
