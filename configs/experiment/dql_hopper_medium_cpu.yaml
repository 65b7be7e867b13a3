# CPU preset for this machine (one shared core): dql on the generated hopper_medium data, short run.
algo: dql
dataset: hopper_medium
gradient_steps: 3000
checkpoint_every: 1000
