# AdaptDiffuser self-evolution on PointMaze umaze at CPU scale:
#   python -m dmzoo.algos.adapt_rounds configs/adapt/pointmaze_umaze_cpu.yaml [key=value ...]
# Round 0 pre-trains the planner (experiment/adapt_diffuser_pointmaze_umaze_cpu.yaml) unless
# `init` names an adapt_diffuser export. Each round plans from 256 training start states with the
# guided planner, keeps the plans whose dynamics error is within the 90th percentile of real
# segments' and whose predicted value reaches the real segments' median, writes them to
# <out_dir>/round<k>.zarr and fine-tunes the diffusion model for 300 iterations on batches that are
# half real segments, half accepted synthetic ones.
train: [experiment=adapt_diffuser_pointmaze_umaze_cpu]
init: null
out_dir: runs/adapt/pointmaze_umaze
rounds: 2
samples: 256
plan_batch: 64
sampling: {candidates: 16, steps: 10, w_cg: 0.1}
filter: {max_dynamics_error: null, min_return: null, dynamics_quantile: 0.9, return_quantile: 0.5,
         calibration_segments: 1024}
finetune: {steps: 300, lr: 3.0e-4, synthetic_fraction: 0.5}
eval: {episodes: 30, num_envs: 10, seed: 0, sampling: {}}
seed: 0
torch_threads: 1
