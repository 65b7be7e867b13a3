defaults:
  - default
  - _self_
wandb:
  project: dmzoo
  name: null
  offline: false
