# CPU preset for this machine (one shared core): bc on the generated hopper_medium_replay data, short run.
algo: bc
dataset: hopper_medium_replay
gradient_steps: 3000
checkpoint_every: 1000
