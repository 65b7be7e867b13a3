# MLP behaviour cloning baseline: 2 x 256 ReLU, tanh output, MSE, batch 256, lr 3e-4.
algo: bc
dataset: hopper-medium
gradient_steps: 1000000
batch_size: 256
seed: 0
checkpoint_every: 50000
data: {}
params:
  hidden_dim: 256
  n_layers: 2
  act: relu
  optimizer: {lr: 3.0e-4, schedule: cosine}
eval:
  task: hopper
  episodes: 30
  num_envs: 10
