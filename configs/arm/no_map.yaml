# @package _global_
# An arm: an agent with its own recipe, swept as one factor (+arm=proj_neural_map_fine,no_map) when
# the agents a grid compares train at different learning rates. NoMap at the main job's recipe
# (train.yaml's ppo.lr 2.5e-4, the recipe chosen on NoMap). Jobs and records are named as a grid
# of agents names them (no_map-<aux set>-s<seed>); the table's factor is `arm`.
defaults:
  - override /agent: no_map
  - _self_
