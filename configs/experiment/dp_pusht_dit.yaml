# @package _global_
# Diffusion Policy with DiT1d (horizon 10) on PushT.
defaults:
  - override /algo: dp
  - override /net: dit1d
  - override /task: pusht
  - override /trainer: gpu
algo:
  horizon: 10
trainer:
  max_steps: 1000000
