# Decision Diffuser's DiT1d (paper: d_model 320, 10 heads, depth 2, about 4 M parameters).
name: DiT1d
params: {emb_dim: 128, d_model: 320, n_heads: 10, depth: 2, dropout: 0.0}
