# A CPU-sized Pearce_MLP.
name: Pearce_MLP
params:
  emb_dim: 64
  hidden_dim: 256
