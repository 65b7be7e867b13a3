# DiffuserLite's per-level denoiser: a small DiT1d (levels are 5-9 points long).
name: DiT1d
params: {d_model: 128, n_heads: 4, depth: 2, emb_dim: 64}
