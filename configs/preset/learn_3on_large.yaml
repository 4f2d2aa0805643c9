# @package _global_
# 3-ON in larger houses (preset=learn_2on_large's: 4-7 rooms of 40-150 m^2, legs 2-12 m), an
# 800-step limit; the rest is preset=learn_3on's. On 200 val episodes: the shortest-path follower
# 100.0 % Success, the frontier explorer with memory 99.5 %, with a 64-step memory 91.0 %, without
# memory 0.0 % (docs/results/explorers_houses/r47_*.json).
#   multion eval preset=learn_3on_large agent=explorer dataset.split=val
# Its training keys are in configs/recipe/learn_3on_large.yaml (train only); eval shares this file.
defaults:
  - learn_3on
  - _self_

scene:
  min_rooms: 4
  max_rooms: 7
  min_area: 40.0
  max_area: 150.0
dataset:
  max_distance: 12.0
task:
  max_steps: 800
