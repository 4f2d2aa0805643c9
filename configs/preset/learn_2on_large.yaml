# @package _global_
# 2-ON in larger houses, where the scripted explorers say a memory of the whole episode has room:
# 4-7 rooms of 40-150 m^2 (at most about 15 x 13 m), two goals of distinct classes, each 2-12 m
# (geodesic) from the point before it, a 600-step limit; the rest is preset=learn_2on's (64x64
# RGB-D, 16 envs). In these houses on 3-ON val (preset=learn_3on_large) the frontier explorer
# with memory succeeds in 99.5 % of episodes, with a 64-step memory in 91.0 %, without memory in
# none (docs/results.md, "Larger houses"). A map agent's map must cover the house from any start
# point: agent.map_size=40 (32 m of 0.8 m cells) with the ProjNeuralMap configs.
#   multion train preset=learn_2on_large agent=no_map seed=0
# Its training keys are in configs/recipe/learn_2on_large.yaml (train only); eval shares this file.
defaults:
  - learn_2on
  - _self_

scene:
  min_rooms: 4
  max_rooms: 7
  min_area: 40.0
  max_area: 150.0
dataset:
  max_distance: 12.0
task:
  max_steps: 600
