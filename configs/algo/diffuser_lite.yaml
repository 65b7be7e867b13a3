# DiffuserLite: a plan refinement process over three rectified-flow levels (DiffuserLite's
# design): 9 coarse waypoints 16 steps apart (a 128-step plan), then 5 points 4 apart filling the
# first coarse interval, then 5 points 1 apart filling the first of those; each level is a small
# DiT1d (net/diffuser_lite_default.yaml) sampled with 3 Euler steps. 16 coarse candidates ranked
# by a critic; actions from an inverse dynamics model on the finest plan. Batch 64, lr 3e-4 as
# for the paper's planners. Segments are plan steps + 1 = 129 rows and never cross an episode end.
name: diffuser_lite
datamodule: trajectory
datamodule_params: {horizon: 129, discount: 0.99, terminal_penalty: -100.0, padding: none}
batch_size: 64
params:
  jumps: [16, 4, 1]
  coarse_points: 9
  critic: {hidden_dim: 256, n_layers: 2}
  inverse_dynamics: {hidden_dim: 256, n_layers: 2}
  normalizer: minmax
  action_steps: 1
  goal_dims: []
  position_dims: []
  ema_decay: 0.995
  ema_every: 1
  ema_start: 1000
  discount: ${algo.datamodule_params.discount}
  optimizer: {lr: 3.0e-4, schedule: cosine}
  sampling: {solver: euler, steps: 3, fine_steps: null, temperature: 1.0, candidates: 16, warm_start: false,
             warm_start_level: 0.5, warm_start_steps: 1, goal_at_end: false}
