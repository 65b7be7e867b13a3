# @package _global_
# Diffuser with the paper's planner hyper-parameters on PointMaze medium: the goal columns of the
# observation (4, 5) are frozen in every plan row, so the plan is goal-conditioned through the
# inpainting mask; segments never run past an episode's end.
defaults:
  - override /algo: diffuser
  - override /task: pointmaze_medium
algo:
  datamodule_params: {padding: none}
  params:
    goal_dims: [4, 5]
    position_dims: [0, 1]
trainer:
  max_steps: 1000000
