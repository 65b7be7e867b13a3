# @package _global_
# Image Diffusion Policy on PushT (paper: batch 64 for image tasks, lr 1e-4): a small ResNet
# encoder with spatial-softmax keypoints and random 84x84 crops, a small Chi_UNet1d.
defaults:
  - override /algo: dp
  - override /net: chi_unet1d_small
  - override /task: pusht_image
  - override /trainer: cpu
algo:
  batch_size: 64
  obs_encoder: {embed_dim: 64, feature_dim: 32, crop_shape: [84, 84], widths: [16, 32, 64], blocks: [1, 1, 1],
                num_keypoints: 16}
callbacks:
  checkpoint:
    every_n_train_steps: 1000
torch_threads: 1
trainer:
  max_steps: 3000
  log_every_n_steps: 50
