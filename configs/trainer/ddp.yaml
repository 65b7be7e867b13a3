# Data-parallel training: one process per device (gloo on CPU, nccl on GPU). On CPU set
# trainer.accelerator=cpu trainer.devices=2.
accelerator: auto
devices: 2
strategy: ddp
precision: 32-true
max_steps: 1000000
log_every_n_steps: 100
enable_progress_bar: true
enable_model_summary: true
gradient_clip_val: null
