# DiffusionBC defaults to Pearce_MLP.
defaults:
  - pearce_mlp
