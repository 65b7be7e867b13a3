# @package _global_
# CPU preset for this machine (one shared core): qgpo on the generated hopper_medium_replay data,
# 4000 gradient steps (the budget DQL and IDQL had in docs/results_offline_rl.md).
defaults:
  - override /algo: qgpo
  - override /task: hopper_medium_replay
  - override /callbacks: offline_rl
torch_threads: 1
trainer:
  max_steps: 4000  # gradient iterations (batches)
  log_every_n_steps: 100
algo:
  params:
    # 16 fake actions x 10 DDPM steps of SfBC_UNet cost ~3.5 s per iteration on one core; 8 x 2
    # steps cost ~0.2 s (measured), the most this budget allows
    fake_actions: {candidates: 8, steps: 2}
