# IDQL (paper RL table): LNResnet behaviour policy (hidden 256, 3 blocks, dropout 0.1), IQL critic
# with expectile 0.7, DDPM with 5 steps, temperature 0.5, 256 candidates re-weighted by the expectile
# weight, batch 256, lr 3e-4, 2e6 gradient steps. Continuous-time VP, so the same checkpoint samples
# at any step count (the sampling study). Rewards scaled by 1000 / (max - min episode return) as in IQL.
algo: idql
dataset: hopper-medium
gradient_steps: 2000000
batch_size: 256
seed: 0
checkpoint_every: 50000
data:
  reward_normalization: returns_range
params:
  network: LNResnet
  network_params: {emb_dim: 64, hidden_dim: 256, n_blocks: 3, dropout: 0.1}
  diffusion: {schedule: linear, discrete_steps: null, prediction: noise}
  critic: {hidden_dim: 256, n_layers: 2, act: relu, layer_norm: false}
  iql_tau: 0.7
  tau: 0.005
  ema_decay: 0.995
  ema_every: 1
  ema_start: 1000
  discount: 0.99
  optimizer: {lr: 3.0e-4, schedule: cosine}
  sampling: {solver: ddpm, steps: 5, temperature: 0.5, candidates: 256, weight: expectile, beta: 10.0,
             selection: sample}
eval:
  task: hopper
  episodes: 30
  num_envs: 10
