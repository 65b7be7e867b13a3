# Diffusion Policy defaults to Chi_UNet1d.
defaults:
  - chi_unet1d
