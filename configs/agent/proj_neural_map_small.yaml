# ProjNeuralMap sized for the small presets' houses (learn_1on / learn_2on / learn_3on: at most
# ~12 x 6 m): a 32 x 32 map of 0.8 m cells (25.6 m, the house from any start point), a 25-cell
# egocentric crop (20 m) and a 16 x 16 projection grid (256 points per frame; the reference
# projects f_o's own 4 x 4 grid at 64 x 64). The cell size, channels and f_m are the reference's.
# 2.3x the end-to-end training rate of the 64-cell map with its 51-cell crop and 32 x 32 grid
# (benchmarks/train_throughput.py, one thread: 159 against 55 env steps/s; NoMap ~350).
#   multion train preset=learn_2on agent=proj_neural_map_small
defaults:
  - proj_neural_map
  - _self_

map_size: 32
crop_size: 25
projection_grid: 16
