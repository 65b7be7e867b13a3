format_version: 1
dmzoo_version: 0.1.0
algorithm: idql
params:
  obs_dim: 11
  action_dim: 3
  discount: 0.99
  optimizer:
    lr: 0.0003
    weight_decay: 0.0
    schedule: cosine
    total_steps: 4000
    grad_norm: 0.0
  sampling:
    solver: ddpm
    steps: 5
    temperature: 0.5
    candidates: 256
    weight: expectile
    beta: 10.0
    selection: sample
  seed: 0
  network: LNResnet
  network_params:
    emb_dim: 64
    hidden_dim: 64
    n_blocks: 3
    dropout: 0.1
  diffusion:
    schedule: linear
    discrete_steps: null
    prediction: noise
  critic:
    hidden_dim: 64
    n_layers: 2
    act: relu
    layer_norm: false
  iql_tau: 0.7
  tau: 0.005
  ema_decay: 0.995
  ema_every: 1
  ema_start: 1000
eval:
  task: hopper
  episodes: 30
  num_envs: 10
