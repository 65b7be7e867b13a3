# CPU preset for this machine (one shared core): idql on the generated hopper_medium data, short run.
algo: idql
dataset: hopper_medium
gradient_steps: 4000
checkpoint_every: 1000
eval:
  # 256 candidates of the paper's LNResnet cost ~20 GFLOP per decision: too slow for 30 episodes on
  # one shared core, so the CPU evaluation draws 16
  sampling: {candidates: 16}
