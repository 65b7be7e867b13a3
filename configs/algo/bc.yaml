# MLP behaviour cloning baseline: 2 x 256 ReLU, tanh output, MSE, batch 256, lr 3e-4.
name: bc
datamodule: transition
datamodule_params: {}
batch_size: 256
params:
  hidden_dim: 256
  n_layers: 2
  act: relu
  optimizer: {lr: 3.0e-4, schedule: cosine}
