# AdaptDiffuser self-evolution on PointMaze umaze at CPU scale:
#   python -m dmzoo.algos.adapt_rounds configs/adapt/pointmaze_umaze_cpu.yaml [key=value ...]
# Round 0 pre-trains the planner (experiment/adapt_diffuser_pointmaze_umaze_cpu.yaml) unless
# `init` names an adapt_diffuser export. Each round plans from 256 training start states with the
# guided planner and keeps the plans that are both among the more dynamically consistent half
# and the better-valued half of what it generated (filter.reference: generated; with
# filter.reference=real the thresholds come from real segments instead, which at this scale
# rejects every plan: docs/results_diffuser_lite.md). The kept plans go to <out_dir>/round<k>.zarr
# and the diffusion model is fine-tuned for 300 iterations on batches that are half real
# segments, half accepted synthetic ones.
train: [experiment=adapt_diffuser_pointmaze_umaze_cpu]
init: null
out_dir: runs/adapt/pointmaze_umaze
rounds: 1
samples: 256
plan_batch: 64
sampling: {candidates: 16, steps: 10, w_cg: 0.1}
filter: {max_dynamics_error: null, min_return: null, dynamics_quantile: 0.5, return_quantile: 0.5,
         calibration_segments: 1024, reference: generated}
finetune: {steps: 300, lr: 3.0e-4, synthetic_fraction: 0.5}
eval: {episodes: 30, num_envs: 10, seed: 0, sampling: {}}
eval_init: true
seed: 0
torch_threads: 1
