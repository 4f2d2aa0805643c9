# @package _global_
# A learning benchmark for a 2-core CPU: the main job's houses and recipe (1-ON in small houses
# of 2-3 rooms, 30-50 m^2, goals 2-6 m away, 150-step limit, 64x64 RGB-D, 16 envs x 128 steps,
# 2 epochs x 4 minibatches, constant lr and clip, max grad norm 0.5, auxiliary gradients
# clipped apart), trained longer than the main job and evaluated on more val episodes.
#   multion train preset=learn_1on agent=no_map seed=0
# Its training keys (the budget: steps, rollout, evaluation episodes) are only in configs/recipe/learn_1on.yaml: eval
# shares this file.
scene:
  min_rooms: 2
  max_rooms: 3
  min_area: 30.0
  max_area: 50.0
dataset:
  num_goals: 1
  num_episodes: 1000
  max_distance: 6.0
task:
  max_steps: 150
num_envs: 16
