# CPU preset for this machine (one shared core): idql on the generated hopper_medium_replay data, short run.
algo: idql
dataset: hopper_medium_replay
gradient_steps: 4000
checkpoint_every: 1000
