# @package _global_
# Diffusion Policy with Chi_Transformer (horizon 10) on PushT.
defaults:
  - override /algo: dp
  - override /net: chi_transformer
  - override /task: pusht
  - override /trainer: gpu
algo:
  horizon: 10
trainer:
  max_steps: 1000000
