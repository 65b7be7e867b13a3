# Diffusion Q-Learning (paper RL table): DQL_MLP actor, DDPM with 5 steps, temperature 0.5,
# 50 candidates ranked by Q, batch 256, lr 3e-4, 2e6 gradient steps. Read by scripts/train/offline_rl.py.
algo: dql
dataset: hopper-medium
gradient_steps: 2000000
batch_size: 256
seed: 0
checkpoint_every: 50000
data:
  reward_normalization: null
params:
  network: DQL_MLP
  network_params: {time_dim: 16, hidden_dim: 256, n_layers: 3}
  diffusion: {schedule: linear, discrete_steps: 5, prediction: noise}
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
eval:
  task: hopper
  episodes: 30
  num_envs: 10
