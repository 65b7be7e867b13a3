# DiT1d; the paper uses horizon 10 with Diffusion Policy and horizon 2 with DiffusionBC.
name: DiT1d
params:
  d_model: 384
  n_heads: 6
  depth: 12
