# CPU preset for this machine (one shared core): edp on the generated hopper_medium data, short run.
algo: edp
dataset: hopper_medium
gradient_steps: 4000
checkpoint_every: 1000
