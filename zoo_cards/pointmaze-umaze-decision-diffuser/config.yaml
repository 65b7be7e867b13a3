format_version: 1
dmzoo_version: 0.1.0
algorithm: decision_diffuser
params:
  obs_dim: 6
  action_dim: 2
  discount: 0.99
  optimizer:
    lr: 0.0005
    weight_decay: 0.0
    schedule: cosine
    total_steps: 5500
    grad_norm: 0.0
  sampling:
    solver: ddim
    steps: 10
    temperature: 0.5
    candidates: 1
    warm_start: false
    warm_start_level: 0.4
    warm_start_steps: 4
    goal_at_end: false
    w_cfg: 1.2
    target_return: 0.9
  seed: 0
  horizon: 32
  network: DiT1d
  network_params:
    emb_dim: 64
    d_model: 64
    n_heads: 4
    depth: 2
    dropout: 0.0
  diffusion:
    schedule: cosine
    discrete_steps: 20
    prediction: noise
  goal_dims:
  - 4
  - 5
  position_dims:
  - 0
  - 1
  normalizer: minmax
  action_steps: 1
  ema_decay: 0.995
  ema_every: 1
  ema_start: 500
  condition:
    name: fourier_scalar
    embed_dim: 64
    dropout: 0.25
  inverse_dynamics:
    hidden_dim: 256
    n_layers: 2
    act: relu
    dropout: 0.0
  next_obs_weight: 10.0
task: pointmaze-umaze
dataset: pointmaze_umaze
train:
  steps: 5500
  seed: 0
  ema:
    max_decay: 0.9999
    min_decay: 0.0
    inv_gamma: 1.0
    power: 0.75
    start_step: 0
    update_every: 1
