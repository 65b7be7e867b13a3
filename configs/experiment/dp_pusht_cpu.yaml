# @package _global_
# The CPU run reported in docs/results.md: a small Chi_UNet1d Diffusion Policy on PushT state.
defaults:
  - override /algo: dp
  - override /net: chi_unet1d_small
  - override /task: pusht
  - override /trainer: cpu
algo:
  batch_size: 128
  optimizer:
    lr: 1.0e-3
    warmup_steps: 200
callbacks:
  ema:
    power: 0.75
  checkpoint:
    every_n_train_steps: 1000
torch_threads: 1
trainer:
  max_steps: 6000
  log_every_n_steps: 100
