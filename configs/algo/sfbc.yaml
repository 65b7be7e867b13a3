# SfBC (Selecting from Behaviour Candidates): SfBC_UNet behaviour diffusion model (net/sfbc_default.yaml),
# continuous-time VP (diffusion/sfbc_default.yaml), an in-sample IQL critic (expectile 0.7; SfBC's
# planning-based critic is replaced by IQL's, see dmzoo/algos/sfbc.py), DDPM with 5 steps, temperature
# 0.5, 50 candidates, one drawn by softmax(20 Q) (the SfBC paper's rule; selection=argmax keeps the
# best); batch 256, lr 3e-4. The paper budget is 2e6 gradient steps (trainer.max_steps=2000000).
# Rewards scaled by 1000 / (max - min episode return) as for IDQL.
name: sfbc
datamodule: transition
datamodule_params: {reward_normalization: returns_range}
batch_size: 256
params:
  critic: {hidden_dim: 256, n_layers: 2, act: relu, layer_norm: false}
  iql_tau: 0.7
  tau: 0.005
  # an IQL critic written by `python -m dmzoo.algos.pretrained iql_critic ...` (path or zoo name);
  # frozen when given unless freeze_critic is false
  pretrained_critic: null
  freeze_critic: null
  ema_decay: 0.995
  ema_every: 1
  ema_start: 1000
  discount: 0.99
  optimizer: {lr: 3.0e-4, schedule: cosine}
  sampling: {solver: ddpm, steps: 5, temperature: 0.5, candidates: 50, selection: softmax, alpha: 20.0}
