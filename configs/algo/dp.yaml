# Diffusion Policy (paper IL table): horizon 16, 2 obs steps, 8 action steps, lr 1e-4, batch 256 (low-dim).
name: dp
horizon: 16
obs_steps: 2
action_steps: 8
batch_size: 256
normalizer: minmax
obs_encoder: {}
optimizer:
  lr: 1.0e-4
  weight_decay: 1.0e-6
  betas: [0.95, 0.999]
  warmup_steps: 500
  schedule: cosine
  total_steps: null  # length of the cosine decay; null: trainer.max_steps
sampling:
  solver: ddpm
  steps: ${task.sampling_steps}
  temperature: 1.0
  diffusion_x_steps: 0
