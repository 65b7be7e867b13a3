# Diffuser (paper RL table): Janner_UNet1d over [state, action] plans of horizon 32 (64 on
# AntMaze), DDPM with 20 steps on 20 discrete levels (diffusion/diffuser_default.yaml), data
# prediction, temperature 0.5, 64 candidates ranked by a HalfJannerUNet1d value head that also
# guides sampling (w_cg), batch 64, lr 3e-4. The value target is the discounted return-to-go to
# the end of the episode (the paper's footnote in appendix D).
name: diffuser
datamodule: trajectory
datamodule_params: {horizon: 32, discount: 0.99, terminal_penalty: -100.0, padding: zero}
batch_size: 64
params:
  horizon: ${algo.datamodule_params.horizon}
  value:
    name: HalfJannerUNet1d
    params: {model_dim: 64, emb_dim: 64, dim_mult: [1, 2, 2, 2], kernel_size: 3}
  action_weight: 10.0
  normalizer: minmax
  action_steps: 1
  goal_dims: []
  position_dims: []
  ema_decay: 0.9999
  ema_every: 1
  ema_start: 1000
  discount: ${algo.datamodule_params.discount}
  optimizer: {lr: 3.0e-4, schedule: cosine}
  sampling: {solver: ddpm, steps: 20, temperature: 0.5, candidates: 64, w_cg: 0.1, warm_start: false,
             warm_start_level: 0.4, warm_start_steps: 4, goal_at_end: false}
