# Chi_UNet1d (Diffusion Policy's CNN): FiLM-conditioned 1-D U-Net; the horizon must be divisible
# by 2 ** (len(dim_mult) - 1).
name: Chi_UNet1d
params:
  model_dim: 256
  emb_dim: 256
  dim_mult: [1, 2, 4]
  kernel_size: 5
