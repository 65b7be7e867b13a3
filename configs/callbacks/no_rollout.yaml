# EMA and checkpoints only (no environment rollouts).
defaults:
  - default
  - _self_
rollout: null
