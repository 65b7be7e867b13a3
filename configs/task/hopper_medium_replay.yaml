# Hopper (gymnasium Hopper-v5) with the generated `hopper_medium_replay` dataset (dmzoo data make hopper_medium_replay).
name: hopper
dataset: hopper_medium_replay
obs_type: low_dim
sampling_steps: 5
data:
  val_fraction: 0.0
  num_workers: 0
