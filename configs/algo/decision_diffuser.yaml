# Decision Diffuser (paper RL table): DiT1d over state-only plans of horizon 32 (64 on AntMaze),
# DDIM with 20 steps on 20 discrete levels (diffusion/decision_diffuser_default.yaml), noise
# prediction, temperature 0.5, one candidate, classifier-free guidance on the normalised return
# (condition dropout 0.25), an inverse dynamics MLP for the action, batch 64, lr 3e-4.
name: decision_diffuser
datamodule: trajectory
datamodule_params: {horizon: 32, discount: 0.99, terminal_penalty: -100.0, padding: zero}
batch_size: 64
params:
  horizon: ${algo.datamodule_params.horizon}
  condition: {name: fourier_scalar, embed_dim: 128, dropout: 0.25}
  inverse_dynamics: {hidden_dim: 256, n_layers: 2, act: relu, dropout: 0.0}
  next_obs_weight: 10.0
  normalizer: minmax
  action_steps: 1
  goal_dims: []
  position_dims: []
  ema_decay: 0.9999
  ema_every: 1
  ema_start: 1000
  discount: ${algo.datamodule_params.discount}
  optimizer: {lr: 3.0e-4, schedule: cosine}
  sampling: {solver: ddim, steps: 20, temperature: 0.5, candidates: 1, w_cfg: 1.2, target_return: 0.9,
             warm_start: false, warm_start_level: 0.4, warm_start_steps: 4, goal_at_end: false}
