# dmzoo train: `dmzoo train algo=dp task=pusht trainer.max_steps=1000` (Hydra overrides).
defaults:
  - algo: dp
  # each algorithm's own default network (net/dp_default.yaml, ...); net=NAME picks another
  - optional net: ${algo}_default
  - optional diffusion: ${algo}_default
  - task: pusht
  - trainer: cpu
  - callbacks: default
  - logger: default
  - _self_
  # presets with the paper's (or this project's CPU) hyper-parameters; last, so they win
  - optional experiment: null

seed: 0
# Run folder (resolved config, checkpoints, logs, export); relative paths are taken from the
# directory the command is started in (the working directory is never changed).
run_dir: runs/${algo.name}-${task.name}/${now:%Y%m%d-%H%M%S}
# A Lightning checkpoint to resume from, or "last" for <run_dir>/checkpoints/last.ckpt.
resume: null
# Dataset root for dataset names (default: $DMZOO_DATA_DIR or ~/.cache/dmzoo/datasets).
data_root: null
# torch intra-op threads (null: torch's default); 1-2 is fastest for small networks on a shared CPU.
torch_threads: null
# Write the EMA model as <run_dir>/export (config.yaml + model.safetensors) when training ends.
export: true

hydra:
  job:
    chdir: false
  run:
    dir: ${run_dir}
  sweep:
    dir: runs/multirun/${now:%Y%m%d-%H%M%S}
    subdir: ${hydra.job.num}
