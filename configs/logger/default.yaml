# CSV and TensorBoard under <run_dir>; set wandb.project=NAME to add Weights & Biases.
csv: true
tensorboard: true
wandb: null
