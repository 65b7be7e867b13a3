# AdaptDiffuser (paper RL table): Diffuser's planner and hyper-parameters (algo/diffuser.yaml:
# Janner_UNet1d, DDPM 20 steps, temperature 0.5, 64 candidates, batch 64, lr 3e-4, horizon 32)
# plus the discriminator of the self-evolution rounds (a one-step dynamics model and a reward
# model), which train on the segments' rewards. Rounds: python -m dmzoo.algos.adapt_rounds
# configs/adapt/<preset>.yaml.
defaults:
  - diffuser
  - _self_
name: adapt_diffuser
datamodule_params: {keys: [obs, action, reward]}
params:
  discriminator: {hidden_dim: 256, n_layers: 2}
