# AdaptDiffuser plans with Diffuser's network.
defaults:
  - diffuser_default
  - _self_
