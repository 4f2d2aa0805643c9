# @package _global_
# ProjNeuralMap-fine at its chosen recipe (arm/proj_neural_map_fine.yaml, ppo.lr 5e-4) with a map
# for preset=learn_2on_large / learn_3on_large's houses (at most about 15 x 13 m): 40 cells of 0.8 m
# (32 m), which covers the house from any start point (the map is centred on the episode start;
# 32 cells leave a far corner out). The crop, f_m and f_o are fine's.
defaults:
  - proj_neural_map_fine
  - _self_

agent:
  map_size: 40
