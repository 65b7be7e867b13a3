accelerator: gpu
devices: 1
strategy: auto
precision: bf16-mixed
max_steps: 1000000
log_every_n_steps: 100
enable_progress_bar: true
gradient_clip_val: null
