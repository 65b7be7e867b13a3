# PointMaze_UMaze-v3 (D4RL maze2d-umaze setting) with the generated `pointmaze_umaze` dataset
# (dmzoo data make pointmaze_umaze). The environment's observation is [x, y, vx, vy, goal_x, goal_y];
# the store keeps the goal in info/goal, so the DataModule appends it to obs (6 numbers per step).
name: pointmaze-umaze
dataset: pointmaze_umaze
obs_type: low_dim
sampling_steps: 20
data:
  val_fraction: 0.0
  num_workers: 0
  concat_keys: {obs: [obs, info/goal]}
