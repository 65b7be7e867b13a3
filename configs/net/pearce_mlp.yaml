# Pearce_MLP (DiffusionBC's MLP sieve): the sample and the observation history are flattened.
name: Pearce_MLP
params:
  emb_dim: 128
  hidden_dim: 512
