# SynthER's residual MLP (paper: LNResnet, width 1024, 6 blocks; fixed Fourier time features, no dropout).
name: LNResnet
params: {emb_dim: 128, hidden_dim: 1024, n_blocks: 6, dropout: 0.0, time_embedding: fourier}
