# dbc: VP diffusion on 100 discrete levels (configs/diffusion/ddpm.yaml); diffusion=NAME picks another.
defaults:
  - ddpm
