# Chi_Transformer (Diffusion Policy's time-series transformer); the paper uses horizon 10 with it.
name: Chi_Transformer
params:
  d_model: 256
  n_heads: 4
  n_layers: 8
  p_drop_attn: 0.3
