# DiffusionBC (paper IL table): Pearce_MLP, horizon 2, 2 obs steps, 1 action step, lr 1e-3,
# batch 512 (low-dim), 50 DDPM steps + 8 Diffusion-X steps.
name: dbc
horizon: 2
obs_steps: 2
action_steps: 1
batch_size: 512
normalizer: minmax
obs_encoder: {}
optimizer:
  lr: 1.0e-3
  weight_decay: 1.0e-6
  betas: [0.95, 0.999]
  warmup_steps: 500
  schedule: cosine
  total_steps: null  # length of the cosine decay; null: trainer.max_steps
sampling:
  solver: ddpm
  steps: 50
  temperature: 1.0
  diffusion_x_steps: 8
