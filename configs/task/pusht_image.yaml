# PushT from the 96x96 camera image plus the agent position, trained on the scripted-expert
# dataset `pusht_image` (dmzoo data make pusht_image): frames from store key `img` (read lazily
# through the chunk cache), the low-dim part from columns 0-1 of `state`.
name: pusht-image
dataset: pusht_image
obs_type: image
image_key: img
lowdim_keys: ["state[:2]"]
action_key: action
sampling_steps: 5
data:
  val_fraction: 0.0
  num_workers: 0
  max_episodes: null
