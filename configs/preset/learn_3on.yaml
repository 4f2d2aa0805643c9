# @package _global_
# 3-ON for a 2-core CPU, the paper's k at a small scale: the main job's houses (2-3 rooms,
# 30-50 m^2), three goals of distinct classes, each 2-6 m (geodesic) from the point before it, a
# 400-step limit, 64x64 RGB-D, 16 envs x 128 steps and the main job's recipe (train.yaml).
# With agent=proj_neural_map_small the map (32 cells of 0.8 m) covers these houses.
# What it reaches at its 300k: ablation=learn_3on (docs/results.md).
#   multion train preset=learn_3on agent=no_map seed=0
# Its training keys (the budget: steps, rollout, evaluation episodes) are only in configs/recipe/learn_3on.yaml: eval
# shares this file.
scene:
  min_rooms: 2
  max_rooms: 3
  min_area: 30.0
  max_area: 50.0
dataset:
  num_goals: 3
  num_episodes: 1000
  min_distance: 2.0
  max_distance: 6.0
task:
  max_steps: 400
num_envs: 16
