# @package _global_
# Decision Diffuser with the paper's planner hyper-parameters on PointMaze umaze: the goal columns
# of the observation (4, 5) are frozen in every plan row; segments never run past an episode's end.
defaults:
  - override /algo: decision_diffuser
  - override /task: pointmaze_umaze
algo:
  datamodule_params: {padding: none}
  params:
    goal_dims: [4, 5]
    position_dims: [0, 1]
trainer:
  max_steps: 1000000
