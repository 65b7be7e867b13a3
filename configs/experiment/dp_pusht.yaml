# @package _global_
# Diffusion Policy with Chi_UNet1d on PushT, the paper's hyper-parameters (1e6 steps on a GPU).
defaults:
  - override /algo: dp
  - override /net: chi_unet1d
  - override /task: pusht
  - override /trainer: gpu
trainer:
  max_steps: 1000000
