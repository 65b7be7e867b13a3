# AdaptDiffuser samples with Diffuser's diffusion model.
defaults:
  - diffuser_default
  - _self_
