# PushT with diffusion_policy's 20-dim keypoint observation (9 block keypoints + agent position).
name: pusht-keypoints
dataset: pusht-keypoints
obs_type: low_dim
obs_key: obs
action_key: action
sampling_steps: 5
data:
  val_fraction: 0.0
  num_workers: 0
  max_episodes: null
