# @package _global_
# CPU preset (one shared core, ~10 minutes): SynthER at width 128 x 3 blocks on hopper_medium_replay,
# the run of docs/results_synther.md. Upsample with fewer DDIM steps than the paper's 128 on a CPU
# (`dmzoo synthesize ... steps=32`; the fidelity-vs-steps table there says what that costs).
defaults:
  - override /algo: synther
  - override /task: hopper_medium_replay
  - override /callbacks: no_rollout
net:
  params: {emb_dim: 64, hidden_dim: 128, n_blocks: 3}
algo:
  params:
    optimizer: {lr: 1.0e-3}
torch_threads: 1
trainer:
  max_steps: 12000
  log_every_n_steps: 200
callbacks:
  ema:
    power: 0.75
  checkpoint:
    every_n_train_steps: 2000
