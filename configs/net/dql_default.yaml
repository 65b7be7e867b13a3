# DQL's actor network (paper: 3 x 256 Mish with a 16-d time embedding).
name: DQL_MLP
params: {time_dim: 16, hidden_dim: 256, n_layers: 3}
