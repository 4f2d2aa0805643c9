# @package _global_
# An arm: an agent with its own recipe, swept as one factor (+arm=proj_neural_map_fine,proj_neural_map_gated).
# ProjNeuralMap-fine whose f_m reads the map crop gated by the current target
# (agent/proj_neural_map_gated.yaml), at ProjNeuralMap-fine's learning rate, 5e-4
# (arm/proj_neural_map_fine.yaml): the two arms differ by the gate alone. A command-line ppo.lr=
# still wins.
defaults:
  - override /agent: proj_neural_map_gated
  - _self_

ppo:
  lr: 5.0e-4
