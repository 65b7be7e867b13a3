# QGPO (contrastive energy prediction): SfBC_UNet behaviour diffusion model (net/qgpo_default.yaml),
# continuous-time VP (diffusion/qgpo_default.yaml), in-support Q-learning over 16 fake actions per
# next state (beta_Q = 1), a time-dependent energy model trained by CEP with beta = 3, and
# energy-guided DPM-Solver sampling with 15 steps, guidance scale 1, temperature 1, one sample per
# state (QGPO's reference settings); batch 256, lr 3e-4. The paper budget is 2e6 gradient steps
# (trainer.max_steps=2000000). Rewards scaled by 1000 / (max - min episode return).
name: qgpo
datamodule: transition
datamodule_params: {reward_normalization: returns_range}
batch_size: 256
params:
  critic: {hidden_dim: 256, n_layers: 2, act: relu, layer_norm: false}
  energy: {emb_dim: 64, hidden_dims: [256, 256, 256], act: silu, time_embedding: fourier}
  q_beta: 1.0
  cep_beta: 3.0
  fake_actions: {candidates: 16, solver: ddpm, steps: 10, temperature: 1.0}
  tau: 0.005
  # the twin Q of a pretrained IQL critic (path or zoo name); frozen when given unless freeze_critic is false
  pretrained_critic: null
  freeze_critic: null
  ema_decay: 0.995
  ema_every: 1
  ema_start: 1000
  discount: 0.99
  optimizer: {lr: 3.0e-4, schedule: cosine}
  sampling: {solver: dpmsolver++2m, steps: 15, temperature: 1.0, guidance_scale: 1.0, candidates: 1,
             selection: argmax, alpha: 20.0}
