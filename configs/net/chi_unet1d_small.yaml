# A CPU-sized Chi_UNet1d (about 1.1 M parameters at 2 action dims) for quick runs on a laptop.
name: Chi_UNet1d
params:
  model_dim: 32
  emb_dim: 32
  dim_mult: [1, 2, 4]
  kernel_size: 5
