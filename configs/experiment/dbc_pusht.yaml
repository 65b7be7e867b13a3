# @package _global_
# DiffusionBC with Pearce_MLP on PushT, the paper's hyper-parameters.
defaults:
  - override /algo: dbc
  - override /net: pearce_mlp
  - override /task: pusht
  - override /trainer: gpu
trainer:
  max_steps: 1000000
