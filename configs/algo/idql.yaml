# IDQL (paper RL table): LNResnet behaviour policy (net/idql_default.yaml), IQL critic with
# expectile 0.7, DDPM with 5 steps, temperature 0.5, 256 candidates re-weighted by the expectile
# weight, batch 256, lr 3e-4. Continuous-time VP (diffusion/idql_default.yaml), so one checkpoint
# samples at any step count. Rewards scaled by 1000 / (max - min episode return) as in IQL.
name: idql
datamodule: transition
datamodule_params: {reward_normalization: returns_range}
batch_size: 256
params:
  critic: {hidden_dim: 256, n_layers: 2, act: relu, layer_norm: false}
  iql_tau: 0.7
  tau: 0.005
  ema_decay: 0.995
  ema_every: 1
  ema_start: 1000
  discount: 0.99
  optimizer: {lr: 3.0e-4, schedule: cosine}
  # a critic trained by `dmzoo pretrain iql_critic ...` (export folder or zoo name); frozen unless
  # freeze_critic=false (null: frozen iff pretrained)
  pretrained_critic: null
  freeze_critic: null
  sampling: {solver: ddpm, steps: 5, temperature: 0.5, candidates: 256, weight: expectile, beta: 10.0,
             selection: sample}
