# SynthER (paper RL table): an LNResnet denoiser (net/synther_default.yaml: width 1024, 6 blocks)
# over whole transitions (s, a, r, s', terminal), continuous-time VP (diffusion/synther_default.yaml),
# DDIM with 128 steps at temperature 1, batch 256, lr 3e-4, 1e5 gradient steps. Rewards stay in the
# dataset's units (no reward normalisation), so synthetic transitions can be stored next to real ones.
name: synther
datamodule: transition
datamodule_params: {reward_normalization: null}
batch_size: 256
params:
  sampling: {solver: ddim, steps: 128, temperature: 1.0, clip_to_data: true}
  optimizer: {lr: 3.0e-4, weight_decay: 0.0, warmup_steps: 0, schedule: cosine}
  # MuJoCo locomotion actions live in [-1, 1]
  action_low: -1.0
  action_high: 1.0
  terminal_threshold: 0.5
  sample_batch_size: 8192
