# IDQL's behaviour network (paper: LNResnet, hidden 256, 3 blocks, dropout 0.1).
name: LNResnet
params: {emb_dim: 64, hidden_dim: 256, n_blocks: 3, dropout: 0.1}
