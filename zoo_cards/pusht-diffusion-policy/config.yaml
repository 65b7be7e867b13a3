format_version: 1
dmzoo_version: 0.1.0
algorithm: dp
params:
  obs_dim: 5
  action_dim: 2
  horizon: 16
  obs_steps: 2
  action_steps: 8
  network: Chi_UNet1d
  network_params:
    model_dim: 32
    emb_dim: 32
    dim_mult:
    - 1
    - 2
    - 4
    kernel_size: 5
  obs_encoder: {}
  obs_type: low_dim
  diffusion:
    schedule: cosine
    discrete_steps: 100
    prediction: noise
  sampling:
    solver: ddpm
    steps: 5
    temperature: 1.0
    diffusion_x_steps: 0
    w_cfg: 1.0
    step_schedule: uniform
  optimizer:
    lr: 0.001
    weight_decay: 1.0e-06
    betas:
    - 0.95
    - 0.999
    warmup_steps: 200
    schedule: cosine
    total_steps: 14000
  normalizer: minmax
  seed: 0
task: pusht
dataset: pusht-state
train:
  steps: 14000
  seed: 0
  ema:
    max_decay: 0.9999
    min_decay: 0.0
    inv_gamma: 1.0
    power: 0.75
    start_step: 0
    update_every: 1
