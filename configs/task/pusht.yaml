# PushT with gym-pusht's state observation [agent_x, agent_y, block_x, block_y, angle], trained on
# the scripted-expert dataset `pusht_state` (dmzoo data make pusht_state).
name: pusht
dataset: pusht-state
obs_type: low_dim
obs_key: obs
action_key: action
sampling_steps: 5
data:
  val_fraction: 0.0
  num_workers: 0
  max_episodes: null
