# Any lightning.Trainer argument can be set here or as trainer.KEY=VALUE.
accelerator: cpu
devices: 1
strategy: auto
precision: 32-true
max_steps: 1000
log_every_n_steps: 50
enable_progress_bar: true
enable_model_summary: true
gradient_clip_val: null
