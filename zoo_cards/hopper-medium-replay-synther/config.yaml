format_version: 1
dmzoo_version: 0.1.0
algorithm: synther
params:
  obs_dim: 11
  action_dim: 3
  network: LNResnet
  network_params:
    emb_dim: 64
    hidden_dim: 128
    n_blocks: 3
    dropout: 0.0
    time_embedding: fourier
  diffusion:
    schedule: linear
    discrete_steps: null
    prediction: noise
  sampling:
    solver: ddim
    steps: 128
    temperature: 1.0
    clip_to_data: true
  optimizer:
    lr: 0.001
    weight_decay: 0.0
    betas:
    - 0.9
    - 0.999
    warmup_steps: 0
    schedule: cosine
    total_steps: 12000
  action_low:
  - -1.0
  - -1.0
  - -1.0
  action_high:
  - 1.0
  - 1.0
  - 1.0
  terminal_threshold: 0.5
  sample_batch_size: 8192
  seed: 0
task: hopper
dataset: hopper_medium_replay
train:
  steps: 12000
  seed: 0
  ema:
    max_decay: 0.9999
    min_decay: 0.0
    inv_gamma: 1.0
    power: 0.75
    start_step: 0
    update_every: 1
